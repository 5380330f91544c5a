//! Logging set-up: `tracing` to stderr for our messages, iceoryx2's own logger quietened.

use std::fmt;

use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer, Registry};

/// Prefixes every line with the process name, so the interleaved stderr of driver, estimator
/// and controller stays readable.
struct WithProcessName<F> {
    name: String,
    inner: F,
}

impl<S, N, F> FormatEvent<S, N> for WithProcessName<F>
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
    F: FormatEvent<S, N>,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        write!(writer, "[{}] ", self.name)?;
        self.inner.format_event(ctx, writer, event)
    }
}

/// Name of this process's executable (`arm-driver-sim`), or `"?"`.
pub fn process_name() -> String {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "?".to_owned())
}

/// Sets up logging once per process:
/// - `tracing` events go to stderr, filtered by `RUST_LOG` (default `info`), each line
///   prefixed with the process name;
/// - iceoryx2's own logger (a separate one) is set to WARN unless `IOX2_LOG_LEVEL` says
///   otherwise: at INFO it reports routine things like config file lookup.
///
/// Calling it again (e.g. from several tests) is harmless.
pub fn init_tracing() {
    init_tracing_with("info", None);
}

/// [`init_tracing`] with another default filter (`RUST_LOG` still wins) and, optionally, one
/// more layer that sees events under its own filter (the bridge counts the refusals zenoh
/// logs at trace level without printing them).
pub fn init_tracing_with(
    default_filter: &str,
    extra: Option<Box<dyn Layer<Registry> + Send + Sync>>,
) {
    crate::parent::die_with_launcher();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default_filter));
    let format = WithProcessName {
        name: process_name(),
        inner: tracing_subscriber::fmt::format().with_target(false),
    };
    let printed = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .event_format(format)
        .with_filter(filter);
    let _ = tracing_subscriber::registry()
        .with(extra)
        .with(printed)
        .try_init();
}
