//! Remote tools' side: a zenoh client session to a bridge ([`Remote`], the `--connect`,
//! `--user` and `--password-file` options) and the parameter client on it ([`RemoteParams`]),
//! which answers as `arm_stage::params::ParamClient` does locally.

use std::path::PathBuf;
use std::time::Duration;

use arm_stage::params::{Answer, ParamClientError, SetOutcome};
use serde_json::json;
use shared_types::remote::REMOTE_VERSION;
use shared_types::remote::{key, Leaf, ParamOp, ParamQuery, ParamReply, StageListing};
use zenoh::Wait;

/// Why a remote session or request failed.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// A configuration zenoh refused, or an unreadable password file.
    #[error("{0}")]
    Config(String),
    /// The session could not be opened (bridge unreachable, credentials refused).
    #[error("{0}")]
    Connect(String),
}

/// Where a remote tool connects, and as whom.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Remote {
    /// A bridge's zenoh endpoint (`tcp/HOST:7447`): work through it instead of this
    /// machine's shared memory.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// User name for the bridge's authentication.
    #[arg(long, value_name = "NAME", requires = "connect")]
    pub user: Option<String>,
    /// File holding the user's password (first line); else `$ARM_BRIDGE_PASSWORD`.
    #[arg(long, value_name = "FILE", requires = "user")]
    pub password_file: Option<PathBuf>,
}

impl Remote {
    /// The client configuration for `endpoint`.
    pub fn config(&self, endpoint: &str) -> Result<zenoh::Config, RemoteError> {
        let mut cfg = json!({
            "mode": "client",
            "connect": { "endpoints": [endpoint] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        });
        if let Some(user) = &self.user {
            let password = self.password()?;
            cfg["transport"] = json!({ "auth": { "usrpwd": {
                "user": user, "password": password,
            } } });
        }
        zenoh::Config::from_json5(&cfg.to_string()).map_err(|e| RemoteError::Config(e.to_string()))
    }

    fn password(&self) -> Result<String, RemoteError> {
        match &self.password_file {
            Some(p) => std::fs::read_to_string(p)
                .map(|s| s.lines().next().unwrap_or("").to_owned())
                .map_err(|e| RemoteError::Config(format!("{}: {e}", p.display()))),
            None => std::env::var("ARM_BRIDGE_PASSWORD").map_err(|_| {
                RemoteError::Config(
                    "--user needs a password: --password-file FILE or $ARM_BRIDGE_PASSWORD".into(),
                )
            }),
        }
    }

    /// A session to the bridge at `--connect`.
    pub fn open(&self) -> Result<zenoh::Session, RemoteError> {
        let endpoint = self
            .connect
            .as_deref()
            .ok_or_else(|| RemoteError::Config("no --connect endpoint".into()))?;
        let cfg = self.config(endpoint)?;
        zenoh::open(cfg).wait().map_err(|e| {
            let hint = if self.user.is_some() {
                "is a bridge listening there, and are the user and password right?"
            } else {
                "is a bridge listening there? One started with --access also needs --user"
            };
            RemoteError::Connect(format!("connecting to {endpoint}: {e} ({hint})"))
        })
    }
}

/// The live parameters of a loop through its bridge.
pub struct RemoteParams {
    session: zenoh::Session,
    key: String,
    timeout: Duration,
}

impl std::fmt::Debug for RemoteParams {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteParams")
            .field("key", &self.key)
            .finish_non_exhaustive()
    }
}

impl RemoteParams {
    /// A client of `domain`'s parameters through the bridge `remote` names; each request
    /// waits up to `timeout` for the bridge's reply.
    pub fn open(
        remote: &Remote,
        domain: &str,
        timeout: Duration,
    ) -> Result<Self, ParamClientError> {
        let session = remote
            .open()
            .map_err(|e| ParamClientError::Setup(e.to_string()))?;
        Ok(Self {
            session,
            key: key(domain, Leaf::Params),
            timeout,
        })
    }

    /// Both stages' values and loop state.
    pub fn get(&self) -> Result<Vec<StageListing>, ParamClientError> {
        match self.ask(ParamOp::Get)? {
            ParamReply::Listing { stages, .. } => Ok(stages),
            other => Err(unexpected(other)),
        }
    }

    /// `name = value` from `at_cycle`; `exact`: at that cycle only (a goal).
    pub fn set(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
        exact: bool,
    ) -> Result<SetOutcome, ParamClientError> {
        let op = ParamOp::Set {
            name: name.to_owned(),
            value: value.to_owned(),
            at_cycle,
            exact,
        };
        match self.ask(op)? {
            ParamReply::Set {
                description,
                epoch,
                cycle,
                ..
            } => Ok(SetOutcome {
                epoch,
                description,
                cycle,
            }),
            other => Err(unexpected(other)),
        }
    }

    fn ask(&self, op: ParamOp) -> Result<ParamReply, ParamClientError> {
        // The bridge's share of the wait: the rest covers the network and the reply.
        let for_loop = self
            .timeout
            .mul_f64(0.8)
            .saturating_sub(Duration::from_millis(50));
        let query = ParamQuery {
            version: REMOTE_VERSION,
            timeout_ms: u32::try_from(for_loop.as_millis()).unwrap_or(u32::MAX),
            op,
        };
        let payload =
            serde_json::to_vec(&query).map_err(|e| ParamClientError::Setup(e.to_string()))?;
        let replies = self
            .session
            .get(&self.key)
            .payload(payload)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| ParamClientError::Setup(format!("querying {}: {e}", self.key)))?;
        let no_answer = || {
            ParamClientError::NoAnswer(format!(
                "no answer on {} within {:?}: is a bridge with --access running for this \
                 domain, and may this user command (the access file's `command` list)?",
                self.key, self.timeout
            ))
        };
        let reply = replies.recv().map_err(|_| no_answer())?;
        let sample = reply.result().map_err(|e| {
            ParamClientError::Setup(format!(
                "{}: error reply: {}",
                self.key,
                e.payload().try_to_string().unwrap_or_default()
            ))
        })?;
        let r: ParamReply = serde_json::from_slice(&sample.payload().to_bytes())
            .map_err(|e| ParamClientError::Setup(format!("{}: unreadable reply: {e}", self.key)))?;
        if r.version() != REMOTE_VERSION {
            return Err(ParamClientError::Setup(format!(
                "the bridge speaks remote contract version {}, this tool {REMOTE_VERSION}: \
                 use tools of the bridge's version",
                r.version()
            )));
        }
        match r {
            ParamReply::Refused { reason, .. } => Err(ParamClientError::Refused(reason)),
            ParamReply::Failed { reason, .. } => Err(ParamClientError::NoAnswer(reason)),
            ok => Ok(ok),
        }
    }
}

fn unexpected(r: ParamReply) -> ParamClientError {
    ParamClientError::Setup(format!("the bridge answered something else: {r:?}"))
}

/// A local stage answer as the remote contract carries it.
pub fn listing_of(a: &Answer) -> StageListing {
    StageListing {
        role: a.role.as_str().to_owned(),
        text: a.text.clone(),
        cycle: a.cycle,
        applied_epoch: a.applied_epoch,
        applied_cycle: a.applied_cycle,
    }
}

/// The loop's live parameters as a tool reaches them: on this machine over `arm/params`, or
/// through a bridge with `--connect` (what `arm-param` and `arm-move` use).
pub enum Params {
    /// This machine's shared memory.
    Local(Box<arm_stage::params::ParamClient>),
    /// A bridge.
    Remote(RemoteParams),
}

impl Params {
    /// Through `remote` if it names a bridge, else locally as node `node_name`.
    pub fn open(
        remote: &Remote,
        domain: &str,
        node_name: &str,
        timeout: Duration,
    ) -> Result<Self, ParamClientError> {
        if remote.connect.is_some() {
            return RemoteParams::open(remote, domain, timeout).map(Self::Remote);
        }
        arm_stage::params::ParamClient::open(domain, node_name, timeout)
            .map(|c| Self::Local(Box::new(c)))
    }

    /// Both stages' listings, estimator first.
    pub fn get(&self) -> Result<Vec<StageListing>, ParamClientError> {
        match self {
            Self::Local(c) => Ok(c.get()?.iter().map(listing_of).collect()),
            Self::Remote(c) => c.get(),
        }
    }

    /// `name = value` from `at_cycle` (none: the next cycle).
    pub fn set(
        &self,
        name: &str,
        value: &str,
        at_cycle: Option<u64>,
    ) -> Result<SetOutcome, ParamClientError> {
        match self {
            Self::Local(c) => c.set(name, value, at_cycle),
            Self::Remote(c) => c.set(name, value, at_cycle, false),
        }
    }

    /// `name = value` at `at_cycle` only, both stages planning it alike (a goal).
    pub fn set_exact(
        &self,
        name: &str,
        value: &str,
        at_cycle: u64,
    ) -> Result<SetOutcome, ParamClientError> {
        match self {
            Self::Local(c) => c.set_exact(name, value, at_cycle),
            Self::Remote(c) => c.set(name, value, Some(at_cycle), true),
        }
    }
}
