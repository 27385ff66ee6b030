//! Byte budgets, so that no number of connections can make the gateway hold unbounded memory:
//!
//! * inbound ([`Metered`]): before it authenticates a connection may read at most
//!   `max_preauth_bytes` in all; after that, an unfinished message beyond the first
//!   [`FREE_INBOUND`] bytes draws on one budget shared by all connections (`max_buffered_bytes`),
//!   and a read that would exceed it fails (that connection closes). With the per-message limit
//!   and the connection cap this bounds what all connections' unfinished frames can hold;
//! * outbound ([`Outbox`]): each connection's queue of messages waiting for the socket is bounded
//!   in bytes (`max_queued_bytes`), urgent messages and data together; past it, data is dropped,
//!   never queued. A small urgent lane (safety answers, refusals, close) is sent before data and
//!   may take the room of queued data (the newest is dropped), never more than the budget.
use std::collections::VecDeque;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::sync::Notify;
use tokio_tungstenite::tungstenite::Message;

/// Bytes of an unfinished inbound message each connection may hold outside the shared budget
/// (so a budget exhausted by others never blocks a small command).
pub const FREE_INBOUND: usize = 4096;

/// Urgent messages queued at most per connection. The e-stop is exempt from the rate limit, so its
/// answers are bounded here, in count and (with the data) in bytes: see [`Outbox`].
pub const URGENT_MAX: usize = 64;

/// Gives the memory the allocator holds free back to the system (glibc keeps what freed
/// connections used in its arenas otherwise: 1 GB stayed resident after a flood had closed).
pub fn return_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free pages of the allocator's own arenas.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Inbound accounting of one connection (shared with its reader).
#[derive(Debug)]
pub struct Meter {
    authed: AtomicBool,
    preauth_left: AtomicUsize,
    /// Bytes read since the last complete message.
    in_progress: AtomicUsize,
    /// Of which charged to the shared budget.
    charged: AtomicUsize,
    global: Arc<AtomicUsize>,
    global_limit: usize,
}

impl Meter {
    /// A meter for a new connection: `authed` if it authenticated in its handshake.
    pub fn new(
        authed: bool,
        preauth: usize,
        global: Arc<AtomicUsize>,
        global_limit: usize,
    ) -> Arc<Meter> {
        Arc::new(Meter {
            authed: AtomicBool::new(authed),
            preauth_left: AtomicUsize::new(preauth),
            in_progress: AtomicUsize::new(0),
            charged: AtomicUsize::new(0),
            global,
            global_limit,
        })
    }

    /// The connection authenticated: the pre-authentication limit no longer applies.
    pub fn authenticate(&self) {
        self.authed.store(true, Ordering::Release);
    }

    /// A complete message was read: its bytes leave the budget.
    pub fn message_done(&self) {
        self.in_progress.store(0, Ordering::Relaxed);
        let c = self.charged.swap(0, Ordering::AcqRel);
        if c > 0 {
            self.global.fetch_sub(c, Ordering::AcqRel);
        }
    }

    /// How many bytes the next read may take (0: none; `Err`: a budget is exhausted).
    fn allowance(&self, want: usize) -> io::Result<usize> {
        let mut n = want;
        if !self.authed.load(Ordering::Acquire) {
            let left = self.preauth_left.load(Ordering::Acquire);
            if left == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    "pre-authentication byte limit reached",
                ));
            }
            n = n.min(left);
        }
        let in_progress = self.in_progress.load(Ordering::Relaxed);
        let free = FREE_INBOUND.saturating_sub(in_progress);
        if n > free {
            let global_free = self
                .global_limit
                .saturating_sub(self.global.load(Ordering::Acquire));
            if free == 0 && global_free == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::OutOfMemory,
                    "the gateway's inbound buffer budget is exhausted",
                ));
            }
            n = n.min(free + global_free);
        }
        Ok(n)
    }

    fn consumed(&self, n: usize) {
        if !self.authed.load(Ordering::Acquire) {
            let _ = self
                .preauth_left
                .fetch_update(Ordering::AcqRel, Ordering::Acquire, |l| {
                    Some(l.saturating_sub(n))
                });
        }
        let before = self.in_progress.fetch_add(n, Ordering::Relaxed);
        let over = (before + n).saturating_sub(FREE_INBOUND.max(before));
        if over > 0 {
            self.charged.fetch_add(over, Ordering::AcqRel);
            self.global.fetch_add(over, Ordering::AcqRel);
        }
    }
}

impl Drop for Meter {
    fn drop(&mut self) {
        self.message_done();
    }
}

/// A stream whose reads are metered by a [`Meter`].
#[derive(Debug)]
pub struct Metered<S> {
    inner: S,
    meter: Arc<Meter>,
}

impl<S> Metered<S> {
    /// Wraps `inner`.
    pub fn new(inner: S, meter: Arc<Meter>) -> Self {
        Metered { inner, meter }
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for Metered<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let n = match self.meter.allowance(buf.remaining().min(8192)) {
            Ok(n) => n,
            Err(e) => return Poll::Ready(Err(e)),
        };
        let mut tmp = [0u8; 8192];
        let mut sub = ReadBuf::new(&mut tmp[..n]);
        match Pin::new(&mut self.inner).poll_read(cx, &mut sub) {
            Poll::Ready(Ok(())) => {
                let got = sub.filled();
                self.meter.consumed(got.len());
                buf.put_slice(got);
                Poll::Ready(Ok(()))
            }
            other => other,
        }
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Metered<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

fn size(m: &Message) -> usize {
    match m {
        Message::Text(t) => t.len(),
        Message::Binary(b) | Message::Ping(b) | Message::Pong(b) => b.len(),
        Message::Close(_) | Message::Frame(_) => 2,
    }
}

#[derive(Debug, Default)]
struct OutState {
    urgent: VecDeque<Message>,
    data: VecDeque<Message>,
    /// Bytes queued, urgent and data.
    bytes: usize,
    /// Of which urgent.
    urgent_bytes: usize,
    dropped: u64,
    closed: bool,
}

/// One connection's outgoing queue (see the module docs).
#[derive(Debug)]
pub struct Outbox {
    state: Mutex<OutState>,
    notify: Notify,
    limit: usize,
    /// All connections' queued bytes (for the status).
    total: Arc<AtomicUsize>,
}

impl Outbox {
    /// An empty outbox holding at most `limit` bytes of data, counted also in `total`.
    pub fn new(limit: usize, total: Arc<AtomicUsize>) -> Arc<Outbox> {
        Arc::new(Outbox {
            state: Mutex::new(OutState::default()),
            notify: Notify::new(),
            limit,
            total,
        })
    }

    fn lock(&self) -> MutexGuard<'_, OutState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues data; gives it back if the byte budget is full (or the outbox closed).
    pub fn push_data(&self, m: Message) -> Result<(), Message> {
        let n = size(&m);
        let mut s = self.lock();
        if s.closed || s.bytes + n > self.limit {
            s.dropped += 1;
            return Err(m);
        }
        s.bytes += n;
        self.total.fetch_add(n, Ordering::AcqRel);
        s.data.push_back(m);
        drop(s);
        self.notify.notify_one();
        Ok(())
    }

    /// Queues an urgent message ahead of all data, dropping the newest data if the byte budget
    /// needs the room; dropped itself if [`URGENT_MAX`] urgent messages or the whole budget in
    /// urgent bytes are already waiting (the client is not reading). Returns whether it was queued.
    pub fn push_urgent(&self, m: Message) -> bool {
        let n = size(&m);
        let mut s = self.lock();
        if s.closed || s.urgent.len() >= URGENT_MAX || s.urgent_bytes + n > self.limit {
            s.dropped += 1;
            return false;
        }
        while s.bytes + n > self.limit {
            let Some(d) = s.data.pop_back() else { break };
            let k = size(&d);
            s.bytes -= k;
            self.total.fetch_sub(k, Ordering::AcqRel);
            s.dropped += 1;
        }
        s.bytes += n;
        s.urgent_bytes += n;
        self.total.fetch_add(n, Ordering::AcqRel);
        s.urgent.push_back(m);
        drop(s);
        self.notify.notify_one();
        true
    }

    /// Queues a close frame as the last message: nothing after it is accepted.
    pub fn close_with(&self, m: Message) {
        let mut s = self.lock();
        if s.closed {
            return;
        }
        s.data.clear();
        let freed = std::mem::take(&mut s.bytes);
        s.bytes = s.urgent_bytes + 2;
        s.urgent_bytes += 2;
        self.total.fetch_sub(freed, Ordering::AcqRel);
        self.total.fetch_add(s.bytes, Ordering::AcqRel);
        s.urgent.push_back(m);
        s.closed = true;
        drop(s);
        self.notify.notify_one();
    }

    /// The next message to write (urgent first); `None` once closed and empty.
    pub async fn pop(&self) -> Option<Message> {
        loop {
            {
                let mut s = self.lock();
                let m = match s.urgent.pop_front() {
                    Some(u) => {
                        s.urgent_bytes = s.urgent_bytes.saturating_sub(size(&u));
                        Some(u)
                    }
                    None => s.data.pop_front(),
                };
                if let Some(m) = m {
                    let n = size(&m).min(s.bytes);
                    s.bytes -= n;
                    self.total.fetch_sub(n, Ordering::AcqRel);
                    return Some(m);
                }
                if s.closed {
                    return None;
                }
            }
            self.notify.notified().await;
        }
    }

    /// Bytes queued now.
    pub fn bytes(&self) -> usize {
        self.lock().bytes
    }

    /// Messages dropped so far (budget full or urgent lane full).
    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

impl Drop for Outbox {
    fn drop(&mut self) {
        let s = self.state.get_mut().unwrap_or_else(|p| p.into_inner());
        self.total.fetch_sub(s.bytes, Ordering::AcqRel);
        s.bytes = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_outbox_bounds_bytes_and_sends_urgent_first() {
        let total = Arc::new(AtomicUsize::new(0));
        let o = Outbox::new(100, total.clone());
        assert!(o.push_data(Message::text("a".repeat(60))).is_ok());
        assert!(o.push_data(Message::text("b".repeat(60))).is_err());
        assert!(o.push_data(Message::text("c".repeat(40))).is_ok());
        // the urgent message takes the room of the newest data (c)
        assert!(o.push_urgent(Message::text("stop")));
        assert_eq!(total.load(Ordering::Acquire), 64);
        assert_eq!(o.pop().await, Some(Message::text("stop")));
        assert_eq!(o.pop().await, Some(Message::text("a".repeat(60))));
        o.close_with(Message::Close(None));
        assert!(o.push_data(Message::text("late")).is_err());
        assert_eq!(o.pop().await, Some(Message::Close(None)));
        assert_eq!(o.pop().await, None);
        assert_eq!(o.dropped(), 3);
        drop(o);
        assert_eq!(total.load(Ordering::Acquire), 0);
    }

    #[tokio::test]
    async fn urgent_messages_count_against_the_byte_budget() {
        let total = Arc::new(AtomicUsize::new(0));
        let o = Outbox::new(1000, total.clone());
        assert!(o.push_data(Message::text("d".repeat(600))).is_ok());
        assert!(o.push_data(Message::text("e".repeat(300))).is_ok());
        // room is made by dropping the newest data, never by exceeding the budget
        assert!(o.push_urgent(Message::text("u".repeat(300))));
        assert_eq!((o.bytes(), o.dropped()), (900, 1));
        let mut queued = 0;
        for _ in 0..10 {
            if o.push_urgent(Message::text("v".repeat(300))) {
                queued += 1;
            }
            assert!(o.bytes() <= 1000, "{}", o.bytes());
        }
        assert_eq!(queued, 2, "urgent bytes are bounded too");
        assert_eq!(total.load(Ordering::Acquire), o.bytes());
        assert_eq!(o.pop().await, Some(Message::text("u".repeat(300))));
        assert!(
            o.push_urgent(Message::text("w".repeat(300))),
            "freed room is reusable"
        );
        o.close_with(Message::Close(None));
        drop(o);
        assert_eq!(total.load(Ordering::Acquire), 0);
    }

    #[test]
    fn the_meter_limits_preauth_and_shares_one_budget() {
        let global = Arc::new(AtomicUsize::new(0));
        let m = Meter::new(false, 100, global.clone(), 10_000);
        assert_eq!(m.allowance(8192).unwrap(), 100);
        m.consumed(100);
        assert!(m.allowance(1).is_err(), "pre-auth limit");
        m.authenticate();
        // the first FREE_INBOUND bytes are free, the rest is charged
        m.consumed(FREE_INBOUND);
        assert_eq!(global.load(Ordering::Acquire), 100);
        assert_eq!(m.allowance(8192).unwrap(), 8192);
        m.consumed(8000);
        let other = Meter::new(true, 0, global.clone(), 10_000);
        other.consumed(FREE_INBOUND + 1900);
        assert_eq!(global.load(Ordering::Acquire), 10_000);
        assert!(m.allowance(1).is_err(), "the shared budget is spent");
        assert_eq!(
            Meter::new(true, 0, global.clone(), 10_000)
                .allowance(10)
                .unwrap(),
            10,
            "a fresh connection still reads its free bytes"
        );
        m.message_done();
        assert_eq!(global.load(Ordering::Acquire), 1900);
        drop(other);
        assert_eq!(global.load(Ordering::Acquire), 0);
    }
}
