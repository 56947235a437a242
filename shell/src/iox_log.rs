//! iceoryx2's own log lines, forwarded to `tracing` so they land in each process's JSON log
//! with its sim time and name, as every other line does.
//!
//! iceoryx2 picks its logger at compile time from cargo features, and two loggers cannot be
//! compiled together: the Zenoh link carrier of `--features hosts` turns on the console
//! logger, which refuses to build beside the `tracing` one. So no logger feature is asked for
//! and this one is installed at run time instead ([`install`]), before iceoryx2 logs anything.

use iceoryx2_log::{Log, LogLevel};

struct ToTracing;

impl Log for ToTracing {
    fn log(&self, level: LogLevel, origin: std::fmt::Arguments, message: std::fmt::Arguments) {
        let origin = origin.to_string();
        match level {
            LogLevel::Trace => tracing::trace!(target: "iceoryx2", origin, "{message}"),
            LogLevel::Debug => tracing::debug!(target: "iceoryx2", origin, "{message}"),
            LogLevel::Info => tracing::info!(target: "iceoryx2", origin, "{message}"),
            LogLevel::Warn => tracing::warn!(target: "iceoryx2", origin, "{message}"),
            LogLevel::Error | LogLevel::Fatal => {
                tracing::error!(target: "iceoryx2", origin, "{message}")
            }
        }
    }
}

static TO_TRACING: ToTracing = ToTracing;

/// Makes iceoryx2 log through `tracing`. Call first thing in `main`; a second call changes
/// nothing (iceoryx2 takes its logger once).
pub fn install() {
    let _ = iceoryx2_log::set_logger(&TO_TRACING);
}
