//! Progress of work that takes more than a few seconds: training epochs, the velocity pass,
//! evaluation, inference and export. On a terminal, indicatif's bar on stderr with the
//! rate and the time left; where stderr is not a terminal (a CI log, a file) nothing, since
//! each stage prints its own summary line when it is done.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

/// One bar, cleared when dropped (on success, error or interruption alike).
pub struct Progress(ProgressBar);

impl Progress {
    /// A bar over `total` `unit`s labelled `label`. `shown` is false on the ranks of a
    /// distributed run that do not print.
    pub fn new(label: impl Into<String>, total: usize, unit: &str, shown: bool) -> Progress {
        let target = if shown { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() };
        let bar = ProgressBar::with_draw_target(Some(total as u64), target);
        let template = format!("{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}} {{rate}}, {{eta}} left");
        let style = ProgressStyle::with_template(&template)
            .expect("a valid template")
            .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.1}/s", s.per_sec());
            })
            .progress_chars("#>.");
        bar.set_style(style);
        bar.set_prefix(label.into());
        Progress(bar)
    }

    /// One more done.
    pub fn advance(&self) {
        self.0.inc(1);
    }

    /// Shown after the count (the last batch's loss, say).
    pub fn say(&self, message: String) {
        self.0.set_message(message);
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

/// A time left as people say it: "90 s" under two minutes, "3.5 min" above.
pub fn duration(secs: f64) -> String {
    if secs < 120.0 {
        format!("{secs:.0} s")
    } else {
        format!("{:.1} min", secs / 60.0)
    }
}
