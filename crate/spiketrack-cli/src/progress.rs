//! Progress on stderr: a bar redrawn in place on a terminal, one line per sequence otherwise
//! (logs of batch runners stay readable).
use crate::results::SeqResult;
use std::io::{IsTerminal, Write};

pub struct Progress {
    name: String,
    total: usize,
    done: usize,
    tty: bool,
    label: String,
    started: std::time::Instant,
}

impl Progress {
    pub fn new(name: &str, total: usize) -> Progress {
        Progress {
            name: name.to_string(),
            total: total.max(1),
            done: 0,
            tty: std::io::stderr().is_terminal(),
            label: String::new(),
            started: std::time::Instant::now(),
        }
    }

    pub fn sequence(&mut self, k: usize, n: usize, name: &str) {
        self.label = format!("[{k}/{n}] {name}");
        self.draw();
    }

    pub fn advance(&mut self, frames: usize) {
        self.done = (self.done + frames).min(self.total);
        self.draw();
    }

    fn draw(&self) {
        if !self.tty {
            return;
        }
        let width = 30;
        let filled = width * self.done / self.total;
        let eta = if self.done > 0 {
            self.started.elapsed().as_secs_f64() * (self.total - self.done) as f64
                / self.done as f64
        } else {
            f64::NAN
        };
        let mut e = std::io::stderr().lock();
        let _ = write!(
            e,
            "\r\x1b[2K{} [{}{}] {}/{} frames, eta {:.0} s  {}",
            self.name,
            "#".repeat(filled),
            ".".repeat(width - filled),
            self.done,
            self.total,
            eta,
            self.label
        );
        let _ = e.flush();
    }

    pub fn done_sequence(&self, r: &SeqResult) {
        let score = match (&r.otb, &r.vot) {
            (Some(o), _) => format!("AUC {:.3} P@20 {:.3}", o.auc, o.precision_20),
            (_, Some(v)) => format!("accuracy {:.3} failures {}", v.accuracy, v.failures),
            _ => String::new(),
        };
        let fps = if r.fps.is_finite() {
            format!(", {:.1} fps", r.fps)
        } else {
            String::new()
        };
        let clear = if self.tty { "\r\x1b[2K" } else { "" };
        eprintln!(
            "{clear}{} {}: {} frames{fps}, {score}",
            self.name, self.label, r.frames
        );
        self.draw();
    }

    pub fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}
