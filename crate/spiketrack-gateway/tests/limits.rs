//! Resource bounds of the gateway binary (issue item 5), measured on the process: its open file
//! descriptors (`/proc/PID/fd`) under a 1024 file limit, and its resident memory
//! (`/proc/PID/status` VmRSS), with many half-open sockets, unauthenticated websockets and
//! unfinished frames. Runs against another build with `SPIKETRACK_GATEWAY_BIN`.
#![cfg(target_os = "linux")] // /proc, ulimit
mod common;

use common::*;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Counts how many of `socks` the gateway closes (EOF or reset) within `ms`.
async fn closed_by_server(socks: Vec<TcpStream>, ms: u64) -> (usize, Duration) {
    let t0 = Instant::now();
    let tasks: Vec<_> = socks
        .into_iter()
        .map(|mut s| {
            tokio::spawn(async move {
                let mut buf = [0u8; 512];
                let deadline = tokio::time::Instant::now() + Duration::from_millis(ms);
                loop {
                    match tokio::time::timeout_at(deadline, s.read(&mut buf)).await {
                        Ok(Ok(0)) | Ok(Err(_)) => return Some(Instant::now()),
                        Ok(Ok(_)) => {}
                        Err(_) => return None,
                    }
                }
            })
        })
        .collect();
    let mut n = 0;
    let mut last = t0;
    for t in tasks {
        if let Ok(Some(at)) = t.await {
            n += 1;
            last = last.max(at);
        }
    }
    (n, last - t0)
}

/// 1100 half-sent HTTP requests against a gateway limited to 1024 files: it keeps its descriptors
/// under the cap, the client with the token still gets in, and every half-open socket is closed
/// within the handshake timeout (5 s) plus a margin.
#[tokio::test]
async fn half_open_requests_cannot_lock_the_client_out() {
    raise_nofile();
    let g = start(&["--token", TOKEN], Some(1024)).await;
    let fds0 = g.fds();
    let mut socks = Vec::new();
    for _ in 0..1100 {
        if let Ok(mut s) = TcpStream::connect(g.addr).await {
            let _ = s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n").await;
            socks.push(s);
        }
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let fds = g.fds();
    let t = Instant::now();
    let st = g.try_status(&format!("?token={TOKEN}")).await;
    let got_in = t.elapsed();
    println!(
        "1100 half-open sockets ({} connected): gateway fds {fds0} -> {fds}; the client with the token got in after {got_in:?}",
        socks.len()
    );
    assert!(st.is_some(), "the authenticated client was locked out");
    assert!(fds <= 256 + 64 + 32, "{fds} descriptors held");
    let n = socks.len();
    let (closed, last) = closed_by_server(socks, 12_000).await;
    println!("{closed} of {n} half-open sockets closed by the gateway, the last after {last:?}");
    assert_eq!(closed, n, "half-open sockets left open");
    assert!(
        wait_for(5000, async || g.fds() <= fds0 + 8).await,
        "descriptors not released: {} (at start {fds0})",
        g.fds()
    );
}

/// 1014 websockets that never authenticate against a gateway limited to 1024 files: the client
/// with the token still gets in, and they are all closed after the authentication deadline.
#[tokio::test]
async fn unauthenticated_websockets_cannot_lock_the_client_out() {
    raise_nofile();
    let g = start(&["--token", TOKEN], Some(1024)).await;
    let fds0 = g.fds();
    let url = g.url("");
    let mut open = Vec::new();
    let t0 = Instant::now();
    for _ in 0..1014 {
        if let Ok(ws) = connect(&url).await {
            open.push(ws);
        }
    }
    let fds = g.fds();
    let t = Instant::now();
    let st = g.try_status(&format!("?token={TOKEN}")).await;
    let got_in = t.elapsed();
    println!(
        "1014 unauthenticated websockets ({} completed their handshake in {:?}): gateway fds {fds0} -> {fds}; the client with the token got in after {got_in:?}",
        open.len(),
        t0.elapsed()
    );
    assert!(st.is_some(), "the authenticated client was locked out");
    assert!(fds <= 256 + 64 + 32, "{fds} descriptors held");
    // all closed by the 5 s authentication deadline (plus a margin on a loaded machine)
    assert!(
        wait_for(12_000, async || g.fds() <= fds0 + 8).await,
        "unauthenticated websockets still open: {} descriptors (at start {fds0})",
        g.fds()
    );
    let st = g.status(&format!("?token={TOKEN}")).await;
    println!("connections: {}", st["connections"]);
    drop(open);
}

/// A websocket handshake on a raw socket, then a text frame header announcing `len` bytes and
/// `send` bytes of its payload (the frame never completes).
async fn unfinished_frame(
    addr: std::net::SocketAddr,
    len: u64,
    send: usize,
    query: &str,
) -> Option<TcpStream> {
    let mut s = TcpStream::connect(addr).await.ok()?;
    let req = format!("GET /{query} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n");
    s.write_all(req.as_bytes()).await.ok()?;
    let mut head = Vec::new();
    let mut b = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        if s.read(&mut b).await.ok()? == 0 {
            return None;
        }
        head.push(b[0]);
    }
    if !head.starts_with(b"HTTP/1.1 101") {
        return None;
    }
    let mut frame = vec![0x81u8, 0x80 | 127];
    frame.extend_from_slice(&len.to_be_bytes());
    frame.extend_from_slice(&[1, 2, 3, 4]);
    let _ = s.write_all(&frame).await;
    let chunk = vec![b'x'; 64 << 10];
    let mut sent = 0;
    while sent < send {
        let n = chunk.len().min(send - sent);
        match tokio::time::timeout(Duration::from_secs(2), s.write_all(&chunk[..n])).await {
            Ok(Ok(())) => sent += n,
            _ => break,
        }
    }
    Some(s)
}

/// 300 connections each holding an unfinished 1 MiB frame: with the default limits (64 KiB
/// messages) and with 1 MiB messages under the shared 16 MiB budget, the gateway's memory stays
/// bounded.
#[tokio::test]
async fn unfinished_frames_are_bounded_in_memory() {
    raise_nofile();
    async fn run(args: &[&str], what: &str) -> (u64, u64) {
        let g = start(args, Some(1024)).await;
        // settle: the first connection allocates the runtime's buffers
        let _ = g.status("").await;
        let rss0 = g.rss_kb();
        let mut held = Vec::new();
        for _ in 0..300 {
            if let Some(s) = unfinished_frame(g.addr, 1 << 20, (1 << 20) - 1, "").await {
                held.push(s);
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let rss = g.rss_kb();
        println!(
            "{what}: 300 unfinished 1 MiB frames: gateway RSS {rss0} kB -> {rss} kB (+{} MB)",
            rss.saturating_sub(rss0) / 1024
        );
        drop(held);
        (rss0, rss)
    }
    let (a0, a) = run(&[], "default limits").await;
    assert!(a < a0 + 32 * 1024, "default limits: {a0} kB -> {a} kB");
    let (b0, b) = run(
        &[
            "--max-message-bytes",
            "1048576",
            "--max-buffered-bytes",
            "16777216",
        ],
        "1 MiB messages, 16 MiB shared budget",
    )
    .await;
    assert!(b < b0 + 48 * 1024, "shared budget: {b0} kB -> {b} kB");
}
