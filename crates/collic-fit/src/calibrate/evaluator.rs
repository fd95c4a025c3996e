//! The parallel, counting, cancellable [`Evaluator`] of a [`Problem`].
//!
//! Evaluations run in parallel on rayon's pool; every worker builds one
//! [`Simulator`](collic_sim::Simulator) per experiment once per batch split
//! (`map_init`) and reuses it for all its runs (the simulator itself does
//! not allocate per run). A diverging simulation costs the objective's
//! finite penalty and is counted; cancellation (an [`AtomicBool`]) is
//! checked before every evaluation. With a [`Journal`] attached (the
//! local stages of a checkpointed calibration), every simulation is
//! recorded, and one the resumed checkpoint recorded is taken from it.

use super::problem::{Fidelity, Problem};
use crate::checkpoint::{Journal, Outcome};
use crate::objective::{Metric, Signals};
use crate::optim::BatchCost;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// A batch result the [`Journal`] can hold.
trait Journaled: Sized {
    const KIND: u8;
    fn outcome(&self) -> Outcome;
    fn from_outcome(o: Outcome) -> Option<Self>;
}

impl Journaled for f64 {
    const KIND: u8 = 0;
    fn outcome(&self) -> Outcome {
        Outcome::Cost(*self)
    }
    fn from_outcome(o: Outcome) -> Option<f64> {
        match o {
            Outcome::Cost(c) => Some(c),
            _ => None,
        }
    }
}

impl Journaled for Vec<f64> {
    const KIND: u8 = 1;
    fn outcome(&self) -> Outcome {
        Outcome::Residuals(self.clone())
    }
    fn from_outcome(o: Outcome) -> Option<Vec<f64>> {
        match o {
            Outcome::Residuals(r) => Some(r),
            _ => None,
        }
    }
}

/// The parallel, counting, cancellable evaluator of a [`Problem`].
pub struct Evaluator<'p> {
    problem: &'p Problem,
    count: AtomicUsize,
    diverged: AtomicUsize,
    outside: AtomicUsize,
    cancel: Option<&'p AtomicBool>,
    fidelity: Fidelity,
    corrections: Option<Signals>,
    smoothing: Option<f64>,
    journal: OnceLock<(Arc<Journal>, u32)>,
}

impl<'p> Evaluator<'p> {
    /// Wrap a problem; `cancel` is polled before every evaluation.
    pub fn new(
        problem: &'p Problem,
        fidelity: Fidelity,
        cancel: Option<&'p AtomicBool>,
    ) -> Evaluator<'p> {
        Evaluator {
            problem,
            fidelity,
            corrections: None,
            smoothing: None,
            journal: OnceLock::new(),
            count: AtomicUsize::new(0),
            diverged: AtomicUsize::new(0),
            outside: AtomicUsize::new(0),
            cancel,
        }
    }

    /// Add `corrections` to every simulated signal before costing it
    /// (output space mapping).
    pub fn with_corrections(mut self, corrections: Signals) -> Evaluator<'p> {
        self.corrections = Some(corrections);
        self
    }

    /// Evaluate the reflex with the smooth law of strain width `w`
    /// ([`SmoothReflex`]); no effect for other controllers.
    pub fn with_smoothing(mut self, w: f64) -> Evaluator<'p> {
        self.smoothing = (w > 0.0).then_some(w);
        self
    }

    /// Records every simulation in `journal` as `source` from now on
    /// (and takes those the resumed checkpoint recorded from it); a
    /// second journal is ignored.
    pub(crate) fn attach(&self, journal: &Arc<Journal>, source: u32) {
        let _ = self.journal.set((journal.clone(), source));
    }

    /// Sets the evaluation and divergence counts (resuming from a
    /// checkpoint: the run counts on from the saved one).
    pub fn restore_counts(&self, evaluations: usize, diverged: usize) {
        self.count.store(evaluations, Ordering::Relaxed);
        self.diverged.store(diverged, Ordering::Relaxed);
    }

    /// Simulations that diverged (given the penalty).
    pub fn diverged(&self) -> usize {
        self.diverged.load(Ordering::Relaxed)
    }

    /// Points requested outside the bounds (always 0; a safety counter
    /// checked by the tests). Such points are clamped before evaluation.
    pub fn outside(&self) -> usize {
        self.outside.load(Ordering::Relaxed)
    }
}

impl Evaluator<'_> {
    /// Evaluate every point of `xs` in parallel: `done` maps a finished
    /// run's responses to the result, `failed` gives a failed run's.
    fn batch<T: Send + Journaled>(
        &self,
        xs: &[Vec<f64>],
        done: impl Fn(&[&collic_sim::Response]) -> T + Sync,
        failed: impl Fn() -> T + Sync,
    ) -> Vec<Option<T>> {
        let p = self.problem;
        let journal = self.journal.get();
        xs.par_iter()
            .map_init(
                || p.workers(self.fidelity).ok(),
                |w, x| {
                    if self.cancelled() {
                        return None;
                    }
                    let mut x = x.clone();
                    if !p.bounds.contains(&x) {
                        self.outside.fetch_add(1, Ordering::Relaxed);
                        p.bounds.project(&mut x);
                    }
                    if let Some((j, source)) = journal {
                        if let Some((diverged, o)) = j.lookup(*source, T::KIND, &x) {
                            if let Some(v) = T::from_outcome(o) {
                                self.count.fetch_add(1, Ordering::Relaxed);
                                if diverged {
                                    self.diverged.fetch_add(1, Ordering::Relaxed);
                                }
                                return Some(v);
                            }
                        }
                    }
                    self.count.fetch_add(1, Ordering::Relaxed);
                    let (v, diverged) = match w.as_mut() {
                        None => (failed(), true),
                        Some(w) => match p.run_smoothed(w, &x, self.smoothing) {
                            Ok(()) => {
                                let rs: Vec<&collic_sim::Response> =
                                    w.iter().map(|s| s.response()).collect();
                                (done(&rs), false)
                            }
                            Err(_) => (failed(), true),
                        },
                    };
                    if diverged {
                        self.diverged.fetch_add(1, Ordering::Relaxed);
                    }
                    if let Some((j, source)) = journal {
                        j.record(*source, &x, diverged, v.outcome());
                    }
                    Some(v)
                },
            )
            .collect()
    }
}

impl BatchCost for Evaluator<'_> {
    fn costs(&self, xs: &[Vec<f64>]) -> Vec<Option<f64>> {
        let o = &self.problem.objective;
        self.batch(
            xs,
            |rs| o.cost_corrected(rs, self.corrections.as_ref()),
            || o.penalty,
        )
    }

    fn evaluations(&self) -> usize {
        self.count.load(Ordering::Relaxed)
    }

    fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::Relaxed))
    }

    fn has_residuals(&self) -> bool {
        self.problem.objective.metric == Metric::Mse
    }

    /// The objective's weighted residual vectors
    /// ([`crate::Objective::residuals`]); a rating objective falls back to
    /// the one-element `sqrt(cost)`.
    fn residuals(&self, xs: &[Vec<f64>]) -> Vec<Option<Vec<f64>>> {
        let o = &self.problem.objective;
        if !self.has_residuals() {
            return self
                .costs(xs)
                .into_iter()
                .map(|c| c.map(|c| vec![c.max(0.0).sqrt()]))
                .collect();
        }
        self.batch(
            xs,
            |rs| o.residuals(rs, self.corrections.as_ref()),
            || o.failed_residuals(),
        )
    }
}
