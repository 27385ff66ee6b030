//! Admission: who may hold a socket, and for how long.
//!
//! * [`Admission`]: a cap on open connections counted at accept time. Connections that have not
//!   authenticated (HTTP requests, websockets before their token) may hold at most
//!   `max - reserved` slots; when they are full, or all slots are, a new connection evicts the
//!   oldest unauthenticated one. Authenticated websockets are never evicted, so a client with the
//!   token gets in however many half-open sockets an attacker holds, and an attacker cannot hold
//!   more file descriptors than the cap.
//! * [`AuthThrottle`]: failed token attempts per peer address, so a client cannot try hundreds of
//!   tokens a second.
//! * [`token_matches`], [`bearer_token`]: the token comparison (constant time) and the
//!   `Authorization: Bearer` parsing (scheme case-insensitive, RFC 7235).
use std::collections::{BTreeMap, HashMap};
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;
use tokio::sync::watch;

/// The shortest token the gateway accepts (an empty or short token is no authentication).
pub const MIN_TOKEN_LEN: usize = 16;

#[derive(Debug, Default)]
struct AdmState {
    next: u64,
    /// Unauthenticated connections, oldest first, with the sender that evicts each.
    pending: BTreeMap<u64, watch::Sender<bool>>,
    authed: usize,
    evicted: u64,
    refused: u64,
}

/// The connection cap (see the module docs).
#[derive(Debug)]
pub struct Admission {
    max: usize,
    max_pending: usize,
    state: Mutex<AdmState>,
}

/// Counts for the status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct AdmissionCounts {
    /// Connections holding a slot now.
    pub open: usize,
    /// Of which not authenticated.
    pub unauthenticated: usize,
    /// Unauthenticated connections closed to make room, since start.
    pub evicted: u64,
    /// Connections refused because every slot was held by authenticated clients, since start.
    pub refused: u64,
}

impl Admission {
    /// At most `max` connections, of which at most `max - reserved` unauthenticated (at least one
    /// of each).
    pub fn new(max: usize, reserved: usize) -> Arc<Admission> {
        let max = max.max(2);
        let max_pending = max.saturating_sub(reserved).clamp(1, max - 1);
        Arc::new(Admission {
            max,
            max_pending,
            state: Mutex::new(AdmState::default()),
        })
    }

    fn lock(&self) -> MutexGuard<'_, AdmState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A slot for a connection just accepted (unauthenticated), evicting the oldest
    /// unauthenticated connection if needed; `None`: every slot is held by authenticated clients.
    pub fn admit(self: &Arc<Self>) -> Option<Slot> {
        let mut s = self.lock();
        let full = s.pending.len() + s.authed >= self.max;
        if full || s.pending.len() >= self.max_pending {
            match s.pending.pop_first() {
                Some((_, evict)) => {
                    let _ = evict.send(true);
                    s.evicted += 1;
                }
                None => {
                    s.refused += 1;
                    return None;
                }
            }
        }
        s.next += 1;
        let id = s.next;
        let (tx, rx) = watch::channel(false);
        s.pending.insert(id, tx);
        Some(Slot {
            adm: self.clone(),
            id,
            authed: AtomicBool::new(false),
            evict: rx,
        })
    }

    /// The counts now.
    pub fn counts(&self) -> AdmissionCounts {
        let s = self.lock();
        AdmissionCounts {
            open: s.pending.len() + s.authed,
            unauthenticated: s.pending.len(),
            evicted: s.evicted,
            refused: s.refused,
        }
    }

    /// The cap.
    pub fn max(&self) -> usize {
        self.max
    }
}

/// One admitted connection's slot; dropping it frees the slot.
#[derive(Debug)]
pub struct Slot {
    adm: Arc<Admission>,
    id: u64,
    authed: AtomicBool,
    evict: watch::Receiver<bool>,
}

impl Slot {
    /// The connection authenticated: it leaves the evictable set. `false` if it was already
    /// evicted (the connection must close).
    pub fn promote(&self) -> bool {
        if self.authed.load(Ordering::Acquire) {
            return true;
        }
        let mut s = self.adm.lock();
        if s.pending.remove(&self.id).is_none() {
            return false;
        }
        s.authed += 1;
        self.authed.store(true, Ordering::Release);
        true
    }

    /// Completes when this connection is evicted (never, once promoted).
    pub async fn evicted(&self) {
        let mut rx = self.evict.clone();
        if rx.wait_for(|v| *v).await.is_ok() {
            return;
        }
        // the sender is gone without evicting: promoted, so never evicted
        std::future::pending::<()>().await
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut s = self.adm.lock();
        if self.authed.load(Ordering::Acquire) {
            s.authed = s.authed.saturating_sub(1);
        } else {
            s.pending.remove(&self.id);
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Bucket {
    tokens: f64,
    at: Instant,
}

/// Failed token attempts per peer address: a token bucket of `burst` failures refilled at `rate`
/// per second. An address over its budget is refused without its token being compared, so a
/// guesser gets at most `rate` tries a second.
#[derive(Debug)]
pub struct AuthThrottle {
    rate: f64,
    burst: f64,
    map: Mutex<HashMap<IpAddr, Bucket>>,
}

/// Addresses remembered at most (older full buckets are forgotten first).
const THROTTLE_ENTRIES: usize = 4096;

impl AuthThrottle {
    /// `rate` failures per second per address, bursts of `burst`.
    pub fn new(rate: f64, burst: f64) -> AuthThrottle {
        AuthThrottle {
            rate: rate.max(0.0),
            burst: burst.max(1.0),
            map: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, HashMap<IpAddr, Bucket>> {
        self.map.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn refill(&self, b: &mut Bucket, now: Instant) {
        b.tokens = (b.tokens + (now - b.at).as_secs_f64() * self.rate).min(self.burst);
        b.at = now;
    }

    /// Whether `ip` may try a token now.
    pub fn allowed(&self, ip: IpAddr) -> bool {
        let now = Instant::now();
        let mut m = self.lock();
        match m.get_mut(&ip) {
            None => true,
            Some(b) => {
                self.refill(b, now);
                b.tokens >= 1.0
            }
        }
    }

    /// `ip` presented a wrong token.
    pub fn failed(&self, ip: IpAddr) {
        let now = Instant::now();
        let mut m = self.lock();
        if m.len() >= THROTTLE_ENTRIES && !m.contains_key(&ip) {
            let (rate, burst) = (self.rate, self.burst);
            m.retain(|_, b| b.tokens + (now - b.at).as_secs_f64() * rate < burst);
            if m.len() >= THROTTLE_ENTRIES {
                // still full of active guessers: forget them all rather than grow
                m.clear();
            }
        }
        let b = m.entry(ip).or_insert(Bucket {
            tokens: self.burst,
            at: now,
        });
        self.refill(b, now);
        b.tokens = (b.tokens - 1.0).max(0.0);
    }
}

/// Whether `presented` equals `expected`, in time that depends only on `expected`'s length.
pub fn token_matches(presented: &str, expected: &str) -> bool {
    let (p, e) = (presented.as_bytes(), expected.as_bytes());
    let mut diff = u8::from(p.len() != e.len());
    for (i, &b) in e.iter().enumerate() {
        diff |= b ^ p.get(i).copied().unwrap_or(!b);
    }
    std::hint::black_box(diff) == 0
}

/// The token of an `Authorization: Bearer <token>` value (the scheme is case-insensitive).
pub fn bearer_token(value: &str) -> Option<&str> {
    let v = value.trim();
    let (scheme, rest) = v.split_once([' ', '\t'])?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return None;
    }
    let t = rest.trim();
    (!t.is_empty() && !t.contains(char::is_whitespace)).then_some(t)
}

/// Why a configured token is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    /// Empty (e.g. `--token "$TOKEN"` with `TOKEN` unset).
    #[error("the token is empty (is the variable it comes from set?)")]
    Empty,
    /// Too short to resist guessing.
    #[error("the token has {0} characters; at least {MIN_TOKEN_LEN} are required")]
    Short(usize),
    /// Whitespace or control characters (it could not be sent as a Bearer token).
    #[error("the token contains whitespace or control characters")]
    Characters,
}

/// Checks a token the gateway is configured with.
pub fn check_token(t: &str) -> Result<(), TokenError> {
    if t.is_empty() {
        return Err(TokenError::Empty);
    }
    if t.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(TokenError::Characters);
    }
    let n = t.chars().count();
    if n < MIN_TOKEN_LEN {
        return Err(TokenError::Short(n));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oldest_unauthenticated_connection_makes_room() {
        let a = Admission::new(4, 1); // 3 unauthenticated at most
        let s1 = a.admit().unwrap();
        let s2 = a.admit().unwrap();
        assert!(s2.promote());
        let _s3 = a.admit().unwrap();
        let _s4 = a.admit().unwrap();
        // full: the next one evicts the oldest unauthenticated (s1), never the authenticated s2
        let s5 = a.admit().unwrap();
        assert!(*s1.evict.borrow());
        assert!(!s1.promote(), "an evicted slot cannot authenticate");
        assert!(!*s2.evict.borrow());
        assert_eq!(a.counts().open, 4);
        drop(s1);
        assert_eq!(a.counts().open, 4, "s1 had already left the table");
        drop(s5);
        assert_eq!(
            a.counts(),
            AdmissionCounts {
                open: 3,
                unauthenticated: 2,
                evicted: 1,
                refused: 0
            }
        );
        // all slots authenticated: a new connection is refused
        let b = Admission::new(2, 1);
        let x = b.admit().unwrap();
        assert!(x.promote());
        let y = b.admit().unwrap();
        assert!(y.promote());
        assert!(b.admit().is_none());
        assert_eq!(b.counts().refused, 1);
        drop(x);
        assert!(b.admit().is_some());
    }

    #[test]
    fn failed_tokens_are_throttled_per_address() {
        let t = AuthThrottle::new(1.0, 3.0);
        let ip: IpAddr = [127, 0, 0, 1].into();
        let other: IpAddr = [127, 0, 0, 2].into();
        for _ in 0..3 {
            assert!(t.allowed(ip));
            t.failed(ip);
        }
        assert!(!t.allowed(ip));
        assert!(t.allowed(other));
        std::thread::sleep(std::time::Duration::from_millis(1100));
        assert!(t.allowed(ip));
    }

    #[test]
    fn tokens_and_bearer() {
        assert!(token_matches("abcdefghijklmnop", "abcdefghijklmnop"));
        assert!(!token_matches("abcdefghijklmnoq", "abcdefghijklmnop"));
        assert!(!token_matches("abcdefghijklmno", "abcdefghijklmnop"));
        assert!(!token_matches("abcdefghijklmnopq", "abcdefghijklmnop"));
        assert!(!token_matches("", "abcdefghijklmnop"));
        assert_eq!(bearer_token("Bearer abc"), Some("abc"));
        assert_eq!(bearer_token("bearer abc"), Some("abc"));
        assert_eq!(bearer_token("BEARER  abc "), Some("abc"));
        assert_eq!(bearer_token("Basic abc"), None);
        assert_eq!(bearer_token("Bearer"), None);
        assert_eq!(bearer_token("Bearer a b"), None);
        assert_eq!(check_token(""), Err(TokenError::Empty));
        assert_eq!(check_token("short"), Err(TokenError::Short(5)));
        assert_eq!(check_token("sixteen chars ok"), Err(TokenError::Characters));
        assert!(check_token("0123456789abcdef").is_ok());
    }
}
