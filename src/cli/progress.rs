//! Progress on stderr: a bar on a terminal, else a plain line every 5 % or 10 s.

use std::io;

use duethoi::pipeline::{Progress, Stage};

/// Progress on stderr: one line per stage, and the denoising steps in tenths.
#[derive(Default)]
pub(crate) struct ProgressLine {
    pub(crate) last: Option<(usize, Stage)>,
}

impl ProgressLine {
    pub(crate) fn report(&mut self, p: Progress) {
        let what = match p.stage {
            Stage::Conditioning => "conditioning (text, contact map, articulation plan)".to_string(),
            // Denoising's own lines follow.
            Stage::Sampling { .. } => return,
            Stage::Denoising { step, steps } => {
                let tenth = |s: usize| s * 10 / steps;
                let previous = match self.last {
                    Some((r, Stage::Denoising { step: s, .. })) if r == p.request => Some(tenth(s)),
                    _ => None,
                };
                if previous == Some(tenth(step)) && step != steps {
                    return;
                }
                format!("denoising step {step}/{steps}")
            }
            Stage::Refining => "decoding hands, proximity cues, refinement, contact fit".to_string(),
            Stage::Done => "done".to_string(),
        };
        self.last = Some((p.request, p.stage));
        eprintln!("duethoi: sample {}/{}: {what}", p.request + 1, p.requests);
    }
}

/// `generate --timings`: wall time per stage, summed over the samples, from the progress reports
/// (each stage runs from its report to the next one's), plus loading and writing as the caller
/// measures them.
#[derive(Default)]
pub(crate) struct StageTimes {
    /// The previous report's stage and when it came.
    last: Option<(Stage, std::time::Instant)>,
    pub(crate) loading: f64,
    conditioning: f64,
    denoising: f64,
    steps: usize,
    refinement: f64,
    pub(crate) writing: f64,
}

impl StageTimes {
    /// Takes a progress report: the time since the previous one goes to the previous stage.
    pub(crate) fn report(&mut self, stage: Stage) {
        let now = std::time::Instant::now();
        if let Some((previous, at)) = self.last {
            let seconds = now.duration_since(at).as_secs_f64();
            match previous {
                Stage::Conditioning => self.conditioning += seconds,
                Stage::Sampling { .. } | Stage::Denoising { .. } => self.denoising += seconds,
                Stage::Refining => self.refinement += seconds,
                Stage::Done => {}
            }
        }
        if let Stage::Sampling { steps } = stage {
            self.steps += steps;
        }
        self.last = Some((stage, now));
    }

    /// One line: each stage's seconds, the mean time per denoising step, and the total.
    pub(crate) fn line(&self, backend: &str, samples: usize) -> String {
        let per_step = if self.steps > 0 { 1e3 * self.denoising / self.steps as f64 } else { 0.0 };
        let total = self.loading + self.conditioning + self.denoising + self.refinement + self.writing;
        format!(
            "timings on {backend}, {samples} sample(s): loading {:.3} s, conditioning {:.3} s, denoising {:.3} s \
             ({} steps, {per_step:.1} ms/step), refinement {:.3} s, writing {:.3} s; total {total:.3} s",
            self.loading, self.conditioning, self.denoising, self.steps, self.refinement, self.writing
        )
    }
}

/// Progress of a count of sequences on stderr, with the rate and the time left: a bar when
/// stderr is a terminal; otherwise (CI, a log) a plain line ([`count_line`]) every 5 % of the
/// total or 10 s, and at the end. The rate counts from when the progress is made.
pub(crate) struct CountProgress {
    pub(crate) what: &'static str,
    pub(crate) started: std::time::Instant,
    pub(crate) bar: Option<indicatif::ProgressBar>,
    pub(crate) schedule: LineSchedule,
}

impl CountProgress {
    /// `what` names the count: `sequences 1200/20000 (6 %), …`.
    pub(crate) fn new(what: &'static str) -> Self {
        use std::io::IsTerminal;
        let bar = io::stderr().is_terminal().then(|| {
            let style = indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:32}] {pos}/{len} ({percent} %), {rate}, ETA {left}",
            )
            .expect("a valid template")
            .progress_chars("=> ")
            .with_key("rate", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.1} seq/s", s.per_sec());
            })
            .with_key("left", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let left = if s.pos() == 0 { "-".to_owned() } else { short_duration(s.eta().as_secs_f64()) };
                let _ = w.write_str(&left);
            });
            let bar = indicatif::ProgressBar::new(0).with_style(style).with_prefix(what);
            bar.enable_steady_tick(std::time::Duration::from_millis(500));
            bar
        });
        Self { what, started: std::time::Instant::now(), bar, schedule: LineSchedule::default() }
    }

    pub(crate) fn update(&mut self, done: usize, total: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        } else if self.schedule.due(done, total, std::time::Instant::now()) {
            eprintln!("{}", count_line(self.what, done, total, self.started.elapsed()));
        }
    }

    /// Leaves the bar drawn as it stands (in full once all is done, short of it after an
    /// error), its line ended.
    pub(crate) fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.abandon();
        }
    }
}

/// When a plain progress line is due: at the first count past 0, at each further 5 % of the total,
/// after 10 s without a line, and at the total; never twice for one count.
#[derive(Default)]
pub(crate) struct LineSchedule {
    pub(crate) last: Option<(usize, std::time::Instant)>,
}

impl LineSchedule {
    pub(crate) fn due(&mut self, done: usize, total: usize, now: std::time::Instant) -> bool {
        let step = |n: usize| n * 20 / total.max(1);
        let due = match self.last {
            _ if done == 0 => false,
            None => true,
            Some((last, _)) if last == done => false,
            Some((last, at)) => {
                done >= total || step(done) > step(last) || now.duration_since(at).as_secs_f32() >= 10.0
            }
        };
        if due {
            self.last = Some((done, now));
        }
        due
    }
}

/// `sequences 1200/20000 (6 %), 14.2 seq/s, ETA 19m 42s`: `done` of `total` after `elapsed`.
pub(crate) fn count_line(what: &str, done: usize, total: usize, elapsed: std::time::Duration) -> String {
    let rate = done as f64 / elapsed.as_secs_f64();
    let eta = if done >= total {
        short_duration(0.0)
    } else if rate.is_finite() && rate > 0.0 {
        short_duration((total - done) as f64 / rate)
    } else {
        "-".to_owned()
    };
    let rate = if rate.is_finite() { rate } else { 0.0 };
    let percent = done * 100 / total.max(1);
    format!("{what} {done}/{total} ({percent} %), {rate:.1} seq/s, ETA {eta}")
}

/// `42s`, `19m 42s`, `2h 05m`: a duration in seconds, to the second under an hour.
pub(crate) fn short_duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m {:02}s", s / 60, s % 60),
        _ => format!("{}h {:02}m", s / 3600, s % 3600 / 60),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_plain_progress_line_gives_the_count_rate_and_time_left() {
        use std::time::Duration;
        let line =
            |done, total, secs| super::count_line("sequences", done, total, Duration::from_secs_f64(secs));
        // 1200 in 84.5 s: 14.2 a second, 18 800 to go in 1324 s.
        assert_eq!(line(1200, 20000, 84.5), "sequences 1200/20000 (6 %), 14.2 seq/s, ETA 22m 04s");
        assert_eq!(line(10, 20, 5.0), "sequences 10/20 (50 %), 2.0 seq/s, ETA 5s");
        assert_eq!(line(1, 20000, 1.0), "sequences 1/20000 (0 %), 1.0 seq/s, ETA 5h 33m");
        assert_eq!(line(20, 20, 4.0), "sequences 20/20 (100 %), 5.0 seq/s, ETA 0s");
        assert_eq!(line(0, 20, 0.0), "sequences 0/20 (0 %), 0.0 seq/s, ETA -");
    }

    #[test]
    fn plain_progress_lines_come_every_five_percent_or_ten_seconds() {
        use std::time::{Duration, Instant};
        let mut schedule = super::LineSchedule::default();
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        assert!(!schedule.due(0, 1000, at(0)), "nothing done yet");
        assert!(schedule.due(1, 1000, at(1)), "the first sequence");
        assert!(!schedule.due(1, 1000, at(1)), "never twice for one count");
        assert!(!schedule.due(49, 1000, at(2)));
        assert!(schedule.due(50, 1000, at(3)), "5 %");
        assert!(!schedule.due(99, 1000, at(12)));
        assert!(schedule.due(100, 1000, at(13)), "10 %");
        assert!(schedule.due(101, 1000, at(23)), "10 s since the last line");
        assert!(!schedule.due(102, 1000, at(24)));
        assert!(schedule.due(1000, 1000, at(25)), "the end");
        assert!(!schedule.due(1000, 1000, at(40)));
    }
}
