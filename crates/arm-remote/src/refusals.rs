//! What zenoh refused, counted: a `tracing` layer that sees zenoh's own reports of a denied
//! message (the access-control list, logged at trace level for every message it drops) and of
//! a refused session (a wrong or missing password, at debug level), without printing them.
//! zenoh offers no other hook for either; its log lines are what it decides by.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::filter::{LevelFilter, Targets};
use tracing_subscriber::layer::Context;
use tracing_subscriber::Layer;

const ACL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";
const ACCEPT_TARGET: &str = "zenoh_transport::unicast::establishment::accept";

/// Refusals since the start, and the last one's words.
#[derive(Debug, Default)]
pub struct Refusals {
    denied: AtomicU64,
    sessions: AtomicU64,
    last: Mutex<String>,
}

impl Refusals {
    /// Messages the access-control list dropped.
    pub fn denied(&self) -> u64 {
        self.denied.load(Ordering::Relaxed)
    }

    /// Sessions refused at authentication.
    pub fn sessions(&self) -> u64 {
        self.sessions.load(Ordering::Relaxed)
    }

    /// zenoh's words for the last refusal.
    pub fn last(&self) -> String {
        self.last.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn note(&self, counter: &AtomicU64, msg: String) {
        counter.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut l) = self.last.lock() {
            *l = msg;
        }
    }
}

/// The layer feeding a [`Refusals`], with the filter it needs (zenoh's trace and debug events
/// of those two modules only).
pub fn layer<S>(counts: Arc<Refusals>) -> impl Layer<S> + Send + Sync
where
    S: Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    let targets = Targets::new()
        .with_target(ACL_TARGET, LevelFilter::TRACE)
        .with_target(ACCEPT_TARGET, LevelFilter::DEBUG);
    RefusalLayer(counts).with_filter(targets)
}

struct RefusalLayer(Arc<Refusals>);

#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: Subscriber> Layer<S> for RefusalLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let target = event.metadata().target();
        let mut m = Message::default();
        event.record(&mut m);
        if target.starts_with(ACL_TARGET) {
            if m.0.contains("is unauthorized to") {
                self.0.note(&self.0.denied, m.0);
            }
        } else if target == ACCEPT_TARGET && is_auth_failure(&m.0) {
            self.0.note(&self.0.sessions, m.0);
        }
    }
}

/// zenoh's handshake errors of its user/password extension (`UsrPwd extension - ...`) and of
/// the authentication extension as a whole (`Auth extension - ...`, a missing password).
fn is_auth_failure(msg: &str) -> bool {
    msg.contains("UsrPwd") || msg.contains("Auth extension")
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn only_zenoh_refusals_are_counted() {
        let counts = Arc::new(Refusals::default());
        let sub = tracing_subscriber::registry().with(layer(counts.clone()));
        tracing::subscriber::with_default(sub, || {
            tracing::trace!(target: "zenoh::net::routing::interceptor::access_control",
                "abc on viewer is unauthorized to Query on arm/x/params");
            tracing::trace!(target: "zenoh::net::routing::interceptor::access_control",
                "abc on viewer is authorized to Put on arm/x/sensor");
            tracing::debug!(target: "zenoh_transport::unicast::establishment::accept",
                "UsrPwd extension - Recv OpenSyn. Invalid password.");
            tracing::debug!(target: "zenoh_transport::unicast::establishment::accept",
                "New transport link accepted");
            tracing::warn!(target: "elsewhere", "UsrPwd is unauthorized to");
            // zenoh's note at start-up, from the extension's own module: no refusal.
            tracing::debug!(target: "zenoh_transport::unicast::establishment::ext::auth::usrpwd",
                "UsrPwd extension - From config. User-password authentication is enabled.");
        });
        assert_eq!((counts.denied(), counts.sessions()), (1, 1));
        assert!(
            counts.last().contains("Invalid password"),
            "{}",
            counts.last()
        );
    }
}
