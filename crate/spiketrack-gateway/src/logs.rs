//! Rate-limited log lines: anything a client can trigger at will (an e-stop publish, a connection, a
//! wrong token) would otherwise write one line per message, so a flood of messages becomes a flood
//! of log. Each kind of line may be written [`BURST`] times at once, then [`PER_S`] times a second;
//! the lines left out are counted, the count is given with the next line of that kind
//! (`suppressed = N`) and, for a kind that went quiet, by [`summarise`] (called every second).
use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Instant;

/// Lines of one kind written at once before the rate applies.
pub const BURST: f64 = 10.0;
/// Lines of one kind written per second after the burst.
pub const PER_S: f64 = 1.0;

#[derive(Debug)]
struct Kind {
    tokens: f64,
    at: Instant,
    /// Left out since the last line of this kind (or summary).
    suppressed: u64,
}

fn state() -> MutexGuard<'static, HashMap<&'static str, Kind>> {
    static STATE: OnceLock<Mutex<HashMap<&'static str, Kind>>> = OnceLock::new();
    STATE
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner())
}

/// Whether a line of `kind` may be written now: `Some(lines left out since the last one)`, or `None`
/// (it is counted instead).
pub fn due(kind: &'static str) -> Option<u64> {
    let now = Instant::now();
    let mut m = state();
    let k = m.entry(kind).or_insert(Kind {
        tokens: BURST,
        at: now,
        suppressed: 0,
    });
    k.tokens = (k.tokens + (now - k.at).as_secs_f64() * PER_S).min(BURST);
    k.at = now;
    if k.tokens >= 1.0 {
        k.tokens -= 1.0;
        Some(std::mem::take(&mut k.suppressed))
    } else {
        k.suppressed += 1;
        None
    }
}

/// Writes one summary line per kind with lines left out and not yet reported; returns how many
/// lines were left out in all.
pub fn summarise() -> u64 {
    let counts: Vec<(&'static str, u64)> = state()
        .iter_mut()
        .filter(|(_, k)| k.suppressed > 0)
        .map(|(n, k)| (*n, std::mem::take(&mut k.suppressed)))
        .collect();
    for (kind, suppressed) in &counts {
        tracing::warn!(kind, suppressed, "repeated log lines left out");
    }
    counts.iter().map(|c| c.1).sum()
}

/// Crates that log whole websocket messages (an `auth` op's token) and handshake requests (an
/// upstream URL's token, its `Authorization` header) at trace level.
pub const CONTENT_LOGGERS: &[&str] = &["tungstenite", "tokio_tungstenite"];

/// Whether a line may be written whatever `RUST_LOG` asks: not a trace line of
/// [`CONTENT_LOGGERS`] (secrets never reach the log, at any level).
pub fn secret_safe(meta: &tracing::Metadata<'_>) -> bool {
    let t = meta.target();
    *meta.level() != tracing::Level::TRACE
        || !CONTENT_LOGGERS.iter().any(|c| {
            t.strip_prefix(c)
                .is_some_and(|r| r.is_empty() || r.starts_with("::"))
        })
}

/// `tracing`'s `$level!` for a line of `$kind`, written only when [`due`] says so, with the count of
/// the lines of that kind left out before it as the field `suppressed`.
#[macro_export]
macro_rules! log_limited {
    ($kind:expr, $level:ident, $($rest:tt)+) => {
        if let Some(suppressed) = $crate::logs::due($kind) {
            tracing::$level!(suppressed, $($rest)+);
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_then_counted() {
        let n = (0..1000).filter(|_| due("test-kind").is_some()).count();
        assert_eq!(n, BURST as usize);
        assert!(summarise() >= 990);
        assert_eq!(state()["test-kind"].suppressed, 0, "reported once");
    }
}
