//! Progress on stderr: an `indicatif` bar on a terminal (hidden otherwise), and one line per
//! sequence either way (logs of batch runners stay readable).
use crate::results::SeqResult;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub struct Progress {
    name: String,
    total: u64,
    label: String,
    bar: ProgressBar,
}

impl Progress {
    pub fn new(name: &str, total: usize) -> Progress {
        let total = total.max(1) as u64;
        // the stderr target draws nothing when stderr is not a terminal
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} frames, eta {eta}  {msg}",
        )
        .map(|s| s.progress_chars("#."))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        bar.set_prefix(name.to_string());
        Progress {
            name: name.to_string(),
            total,
            label: String::new(),
            bar,
        }
    }

    pub fn sequence(&mut self, k: usize, n: usize, name: &str) {
        self.label = format!("[{k}/{n}] {name}");
        self.bar.set_message(self.label.clone());
    }

    pub fn advance(&mut self, frames: usize) {
        let done = (self.bar.position() + frames as u64).min(self.total);
        self.bar.set_position(done);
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
        // the bar steps aside for the line (and is redrawn under it)
        self.bar.suspend(|| {
            eprintln!(
                "{} {}: {} frames{fps}, {score}",
                self.name, self.label, r.frames
            )
        });
    }

    pub fn finish(&self) {
        self.bar.finish();
        // the last bar stays; what follows starts on its own line
        if !self.bar.is_hidden() {
            eprintln!();
        }
    }
}
