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

impl Bucket {
    fn full(burst: f64, at: Instant) -> Bucket {
        Bucket { tokens: burst, at }
    }

    fn refill(&mut self, rate: f64, burst: f64, now: Instant) {
        self.tokens = (self.tokens + (now - self.at).as_secs_f64() * rate).min(burst);
        self.at = now;
    }
}

#[derive(Debug)]
struct Throttled {
    /// Per address; the last failure's time is the bucket's `at`.
    per_ip: HashMap<IpAddr, Bucket>,
    /// All addresses together.
    global: Bucket,
    /// Addresses that presented the right token, and when (exempt from the global budget).
    trusted: HashMap<IpAddr, Instant>,
}

/// Failed token attempts: a token bucket of failures per peer address (`burst` at once, refilled at
/// `rate` a second), and one for all addresses together, so a guesser with many source addresses
/// (on loopback, all of 127.0.0.0/8) gets no more than the global rate. An attempt over either
/// budget is refused without its token being compared. An address that presented the right token
/// in the last [`TRUSTED_FOR`] is exempt from the global budget (not from its own), so a guessing
/// flood from other addresses does not lock its user out: the worst case is the global rate plus
/// the per-address rate of each of at most [`TRUSTED_ENTRIES`] such addresses.
///
/// The per-address table holds at most [`THROTTLE_ENTRIES`] addresses; a new one evicts the entry
/// that carries least (the most budget left, the oldest among equals), never the whole table, so
/// fresh addresses cannot wash a throttled one out.
#[derive(Debug)]
pub struct AuthThrottle {
    rate: f64,
    burst: f64,
    global_rate: f64,
    global_burst: f64,
    capacity: usize,
    state: Mutex<Throttled>,
}

/// Addresses remembered at most.
pub const THROTTLE_ENTRIES: usize = 4096;
/// Addresses exempt from the global budget at most (the most recent successes).
pub const TRUSTED_ENTRIES: usize = 16;
/// How long a right token exempts its address from the global budget.
pub const TRUSTED_FOR: std::time::Duration = std::time::Duration::from_secs(3600);

impl AuthThrottle {
    /// `(rate, burst)` failures per second per address and for all addresses together.
    pub fn new(per_ip: (f64, f64), global: (f64, f64)) -> AuthThrottle {
        AuthThrottle::with_capacity(per_ip, global, THROTTLE_ENTRIES)
    }

    /// [`AuthThrottle::new`] remembering at most `capacity` addresses.
    pub fn with_capacity(per_ip: (f64, f64), global: (f64, f64), capacity: usize) -> AuthThrottle {
        let burst = per_ip.1.max(1.0);
        let global_burst = global.1.max(1.0);
        AuthThrottle {
            rate: per_ip.0.max(0.0),
            burst,
            global_rate: global.0.max(0.0),
            global_burst,
            capacity: capacity.max(1),
            state: Mutex::new(Throttled {
                per_ip: HashMap::new(),
                global: Bucket::full(global_burst, Instant::now()),
                trusted: HashMap::new(),
            }),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Throttled> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The global budget refilled to `now`, or `None` when `ip` is exempt from it (it presented the
    /// right token within [`TRUSTED_FOR`]).
    fn global_for<'s>(
        &self,
        s: &'s mut Throttled,
        ip: IpAddr,
        now: Instant,
    ) -> Option<&'s mut Bucket> {
        let trusted = s
            .trusted
            .get(&ip)
            .is_some_and(|t| now.duration_since(*t) < TRUSTED_FOR);
        if trusted {
            return None;
        }
        s.global.refill(self.global_rate, self.global_burst, now);
        Some(&mut s.global)
    }

    /// Whether `ip` may try a token now.
    pub fn allowed(&self, ip: IpAddr) -> bool {
        let now = Instant::now();
        let mut s = self.lock();
        if let Some(g) = self.global_for(&mut s, ip, now) {
            if g.tokens < 1.0 {
                return false;
            }
        }
        match s.per_ip.get_mut(&ip) {
            None => true,
            Some(b) => {
                b.refill(self.rate, self.burst, now);
                b.tokens >= 1.0
            }
        }
    }

    /// `ip` presented a wrong token.
    pub fn failed(&self, ip: IpAddr) {
        let now = Instant::now();
        let mut s = self.lock();
        if let Some(g) = self.global_for(&mut s, ip, now) {
            g.tokens = (g.tokens - 1.0).max(0.0);
        }
        if s.per_ip.len() >= self.capacity && !s.per_ip.contains_key(&ip) {
            let (rate, burst) = (self.rate, self.burst);
            // the entry that carries least: the most budget left (a refilled bucket holds nothing),
            // the oldest among equals; a throttled address is the last to go
            let left = |x: &Bucket| (x.tokens + (now - x.at).as_secs_f64() * rate).min(burst);
            let victim = s
                .per_ip
                .iter()
                .min_by(|a, b| left(b.1).total_cmp(&left(a.1)).then(a.1.at.cmp(&b.1.at)))
                .map(|(ip, _)| *ip);
            if let Some(v) = victim {
                s.per_ip.remove(&v);
            }
        }
        let b = s.per_ip.entry(ip).or_insert(Bucket::full(self.burst, now));
        b.refill(self.rate, self.burst, now);
        b.tokens = (b.tokens - 1.0).max(0.0);
    }

    /// `ip` presented the right token: exempt from the global budget for [`TRUSTED_FOR`].
    pub fn succeeded(&self, ip: IpAddr) {
        let now = Instant::now();
        let mut s = self.lock();
        if s.trusted.len() >= TRUSTED_ENTRIES && !s.trusted.contains_key(&ip) {
            if let Some(oldest) = s.trusted.iter().min_by_key(|e| *e.1).map(|e| *e.0) {
                s.trusted.remove(&oldest);
            }
        }
        s.trusted.insert(ip, now);
    }

    /// Addresses remembered now (for tests and the status).
    pub fn entries(&self) -> usize {
        self.lock().per_ip.len()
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
        let t = AuthThrottle::new((1.0, 3.0), (100.0, 100.0));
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
    fn the_global_budget_bounds_many_addresses_and_spares_trusted_ones() {
        let t = AuthThrottle::new((1.0, 10.0), (5.0, 20.0));
        let user: IpAddr = [127, 0, 0, 1].into();
        t.succeeded(user);
        let mut checked = 0;
        for i in 0..1000u32 {
            let ip: IpAddr = [127, 1, (i >> 8) as u8, i as u8].into();
            if t.allowed(ip) {
                checked += 1;
                t.failed(ip);
            }
        }
        assert!((20..=21).contains(&checked), "{checked} checked");
        assert!(
            t.allowed(user),
            "an address that had the token is not locked out"
        );
        for _ in 0..10 {
            t.failed(user);
        }
        assert!(!t.allowed(user), "but its own budget still applies");
    }

    #[test]
    fn a_full_table_evicts_one_entry_never_the_throttled() {
        let t = AuthThrottle::with_capacity((1.0, 10.0), (1e9, 1e9), 100);
        let throttled: IpAddr = [127, 0, 0, 9].into();
        for _ in 0..10 {
            t.failed(throttled);
        }
        assert!(!t.allowed(throttled));
        for i in 0..4100u32 {
            t.failed([127, 2, (i >> 8) as u8, i as u8].into());
            assert!(t.entries() <= 100);
        }
        // the throttled address has the oldest entry: evicting by age alone would give it a fresh
        // budget
        let mut fresh = 0;
        while t.allowed(throttled) && fresh < 20 {
            t.failed(throttled);
            fresh += 1;
        }
        assert!(fresh <= 2, "{fresh} fresh tries after 4100 other failures");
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
