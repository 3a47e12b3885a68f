//! Bookkeeping of the registration loop, kept out of it: the progress bar, the loss
//! history, and the per-stage stopwatch.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::Serialize;

/// Wall-clock time of a registration: seconds per stage, and the mean time of one
/// iteration and of its parts in milliseconds.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    /// [`Registrar::new`](crate::Registrar::new): cleaning, unit frames, the Poisson
    /// factorisation and the geometry losses' set-up (not what a caller does before `run`).
    pub setup_s: f64,
    /// The optimisation loop and the final solve.
    pub optimize_s: f64,
    pub iteration_ms: f64,
    /// Poisson solve (or displacement update) per iteration.
    pub solve_ms: f64,
    /// Per loss term: its host evaluation (on whichever core ran it) and its graph node.
    pub losses_ms: BTreeMap<String, f64>,
    /// The host terms' side-by-side evaluation (wall): less than the sum of their parts
    /// when both cores work.
    pub host_terms_ms: f64,
    /// All regularizers together.
    pub regularizers_ms: f64,
    /// Reading the total, backward pass and gradient collection.
    pub backward_ms: f64,
    pub optimizer_ms: f64,
}

/// Accumulates the time of each part of the loop over the iterations.
#[derive(Default)]
pub struct Stopwatch {
    pub solve: Duration,
    pub losses: BTreeMap<String, Duration>,
    pub host_terms: Duration,
    pub regularizers: Duration,
    pub backward: Duration,
    pub optimizer: Duration,
}

impl Stopwatch {
    /// Adds `took` to the loss `name`.
    pub fn add_loss(&mut self, name: &str, took: Duration) {
        *self.losses.entry(name.to_string()).or_default() += took;
    }

    /// The per-iteration means over `iterations`, with the set-up and loop totals.
    pub fn timings(&self, setup_s: f64, optimize: Duration, iterations: usize) -> Timings {
        let per = |d: Duration| {
            if iterations == 0 {
                0.0
            } else {
                1e3 * d.as_secs_f64() / iterations as f64
            }
        };
        Timings {
            setup_s,
            optimize_s: optimize.as_secs_f64(),
            iteration_ms: per(optimize),
            solve_ms: per(self.solve),
            losses_ms: self
                .losses
                .iter()
                .map(|(k, d)| (k.clone(), per(*d)))
                .collect(),
            host_terms_ms: per(self.host_terms),
            regularizers_ms: per(self.regularizers),
            backward_ms: per(self.backward),
            optimizer_ms: per(self.optimizer),
        }
    }
}

/// Unweighted term values, by name.
pub type TermValues = BTreeMap<String, f64>;

/// The progress bar (optional) and the history of the term values.
pub struct Monitor {
    bar: Option<indicatif::ProgressBar>,
    n_iter: usize,
    every: usize,
    pub history: Vec<(usize, TermValues)>,
}

impl Monitor {
    /// Records every `n_iter / 50`-th iteration (and the last); shows a bar if `progress`.
    pub fn new(n_iter: usize, progress: bool) -> Self {
        let bar = progress.then(|| {
            let b = indicatif::ProgressBar::new(n_iter as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b
        });
        Self {
            bar,
            n_iter,
            every: (n_iter / 50).max(1),
            history: Vec::new(),
        }
    }

    /// After iteration `it` with these term values.
    pub fn record(&mut self, it: usize, values: &TermValues) {
        if it.is_multiple_of(self.every) || it + 1 == self.n_iter {
            self.history.push((it, values.clone()));
        }
        if let Some(b) = &self.bar {
            if it.is_multiple_of(10) {
                let msg: Vec<String> = values.iter().map(|(k, v)| format!("{k} {v:.3e}")).collect();
                b.set_message(msg.join("  "));
            }
            b.inc(1);
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}
