//! Checkpoint / resume of a calibration (issue 16, item 2).
//!
//! A [`Checkpoint`] (`collic-checkpoint/1`, CBOR: the solver states carry
//! infinite costs, which JSON cannot) is written after every swarm
//! generation through argmin's checkpointing hook (the [`Swarm`] solver
//! with its ChaCha8 stream mid-sequence, the argmin [`SwarmState`] with
//! every particle) and once more when the swarm stage has ended (its
//! result). Every checkpoint carries the evaluation counts of the search
//! evaluator, so a resumed run counts on from where the saved one was, and
//! a fingerprint of the problem and options: a checkpoint of another
//! calibration is refused ([`Checkpoint::check`]).
//!
//! Resuming from a `swarm` checkpoint continues the swarm exactly where
//! the saved generation left it (same random stream, same particles), so
//! a resumed fit with the same seed gives the same result as an
//! uninterrupted one, and at most the generation that was running when
//! the process died is evaluated twice. Resuming from `swarm_done` skips
//! the swarm and runs the local stages from their start.
//!
//! The Levenberg–Marquardt stages of a least-squares fit (delay slices,
//! multi-start, fine, restart: batches of parallel searches) write a
//! `local` checkpoint ([`Stage::Local`], [`LocalProgress`]) after every
//! iteration of every search (argmin's checkpointing hook on each
//! [`Lm`] Executor) and after every batch: the swarm's result, the
//! finished batches' results and, for the running batch, each search's
//! solver and state (or its result, or that it has not started). The
//! stages draw no random numbers and are deterministic given the swarm's
//! result, so a resumed run replays the finished batches without a
//! simulation, continues every running search from its last iteration
//! and goes on: the same result as an uninterrupted run, with at most
//! the iteration each running search was in when the process died done
//! twice. (The divergence count of searches that were running is only
//! known from the batch's start: a diverged simulation in them before the
//! kill is not counted.)
//!
//! The other local methods (the reflex's delay slices and multi-start
//! simplex searches, its smoothing-width continuation, its exact-law
//! simplex and Gauss-Newton polish; the rating objectives'
//! BFGS searches and output space mapping) and the finite-difference
//! Hessian after them keep a [`Journal`]: every simulation (evaluator,
//! point, outcome) is recorded and a [`Stage::Journal`] checkpoint is
//! written every [`JOURNAL_EVERY`] simulations and at every stage change.
//! These stages are deterministic given the swarm's result too, so a
//! resumed run repeats them and takes each recorded simulation from the
//! journal instead of running it: the same result bit for bit, the same
//! counts, and at most [`JOURNAL_EVERY`] simulations (plus the parallel
//! batch that was running) done twice.
//!
//! Every stage of a resumed fit says so in its [`StageReport`]
//! (`resumed_from`: the checkpoint's simulations; a stage done entirely
//! by the earlier attempt has the stop reason `resumed_from`).
//!
//! [`StageReport`]: crate::calibrate::StageReport
//!
//! Where checkpoints go is the caller's [`CheckpointSink`]: a file for
//! `collic calibrate --checkpoint`, the job's row in the store (written
//! only by the job's lease holder) for the service.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use argmin::core::checkpointing::{Checkpoint as ArgminCheckpoint, CheckpointingFrequency};
use argmin::core::{Executor, State};
use serde::{Deserialize, Serialize};

use crate::fit_error::FitError;
use crate::objective::Signals;
use crate::optim::{
    lean_state, BatchCost, Bounds, Lm, LmCheckpoint, LmResult, LmState, Oracle, Progress,
    ProgressFn, PsoOptions, PsoResult, Stop, Swarm, SwarmState,
};

/// Schema name of [`Checkpoint`].
pub const CHECKPOINT_SCHEMA: &str = "collic-checkpoint/1";

/// The stage a checkpoint was written in, with what resumes it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum Stage {
    /// After a swarm generation: the solver (settings, random stream,
    /// adaptive state, history) and argmin's state (particles, best).
    Swarm {
        /// The solver.
        solver: Swarm,
        /// Its state.
        state: SwarmState,
    },
    /// The swarm stage ended with this result (unit-cube coordinates).
    SwarmDone {
        /// The result.
        result: PsoResult,
    },
    /// Inside the Levenberg–Marquardt stages (delay slices, multi-start,
    /// fine, restart): the swarm's result and every batch of searches
    /// done or running.
    Local {
        /// The swarm's result (unit-cube coordinates).
        result: PsoResult,
        /// The local stages so far.
        local: LocalProgress,
    },
    /// Inside the local stages of the other methods (the reflex's simplex
    /// and Gauss-Newton polish, the rating objectives' BFGS and output
    /// space mapping, the uncertainty's finite-difference Hessian): the
    /// swarm's result and every simulation since, in order ([`Entry`]).
    Journal {
        /// The swarm's result (unit-cube coordinates).
        result: PsoResult,
        /// Search-step (evaluations, diverged) at the swarm's end.
        swarm: (usize, usize),
        /// The local stage running when it was written.
        stage: String,
        /// The simulations of the local stages.
        entries: Vec<Entry>,
    },
}

impl Stage {
    /// `swarm`, `swarm_done` or `local`.
    pub fn name(&self) -> &'static str {
        match self {
            Stage::Swarm { .. } => "swarm",
            Stage::SwarmDone { .. } => "swarm_done",
            Stage::Local { .. } => "local",
            Stage::Journal { .. } => "journal",
        }
    }
}

/// What one journalled simulation gave (see [`Journal`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// A cost.
    Cost(f64),
    /// A residual vector.
    Residuals(Vec<f64>),
    /// Simulated signals (`None`: the run failed).
    Signals(Option<Signals>),
}

impl Outcome {
    /// 0: cost, 1: residuals, 2: signals (part of the journal's key: the
    /// same point may be asked for a cost and for residuals).
    pub fn kind(&self) -> u8 {
        match self {
            Outcome::Cost(_) => 0,
            Outcome::Residuals(_) => 1,
            Outcome::Signals(_) => 2,
        }
    }
}

/// One simulation of the local stages (a [`Stage::Journal`] entry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Which evaluator asked (search step, fine step, a space-mapping
    /// pass's corrected model, ...): [`Journal`] sources.
    pub source: u32,
    /// The point (bounds-projected parameters).
    pub x: Vec<f64>,
    /// The simulation diverged (the outcome is the penalty).
    pub diverged: bool,
    /// What it gave.
    pub outcome: Outcome,
}

/// One search of a batch of parallel Levenberg–Marquardt searches.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum SearchSlot {
    /// Not started yet.
    Pending,
    /// Running: the solver and its (lean, see [`lean_state`]) state
    /// after its last completed iteration.
    Running {
        /// The solver (iterate, residuals, Jacobian, damping, history,
        /// evaluation count).
        solver: Lm,
        /// argmin's state (iteration, limits, best point).
        state: LmState,
    },
    /// Finished.
    Done {
        /// Its result.
        result: LmResult,
    },
}

impl SearchSlot {
    /// Evaluations this search has done.
    pub fn evaluations(&self) -> usize {
        match self {
            SearchSlot::Pending => 0,
            SearchSlot::Running { solver, .. } => solver.evaluations(),
            SearchSlot::Done { result } => result.result.evaluations,
        }
    }
}

/// A batch of parallel Levenberg–Marquardt searches of the local stages.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Batch {
    /// Its stage (`delay_slices`, `multi_start`, `fine`, `restart`).
    pub stage: String,
    /// Evaluated at the fine step (else at the search step).
    pub fine: bool,
    /// Search-step evaluations and divergences when the batch started.
    pub search_base: (usize, usize),
    /// Fine-step evaluations and divergences when the batch started.
    pub fine_base: (usize, usize),
    /// Its searches, in start order.
    pub slots: Vec<SearchSlot>,
    /// (search, fine) (evaluations, diverged) when it finished.
    #[serde(default)]
    pub end: Option<((usize, usize), (usize, usize))>,
}

impl Batch {
    /// (search, fine) evaluation and divergence counts reached by the
    /// searches saved in the slots (divergences only as of the batch's
    /// start: the searches do not count theirs).
    fn counts(&self) -> ((usize, usize), (usize, usize)) {
        if let Some(end) = self.end {
            return end;
        }
        let done: usize = self.slots.iter().map(SearchSlot::evaluations).sum();
        if self.fine {
            (
                self.search_base,
                (self.fine_base.0 + done, self.fine_base.1),
            )
        } else {
            (
                (self.search_base.0 + done, self.search_base.1),
                self.fine_base,
            )
        }
    }
}

/// What the Levenberg–Marquardt stages have done (in a [`Stage::Local`]
/// checkpoint). The stages are deterministic given the swarm's result, so
/// a resumed run replays the finished batches from here (no simulation),
/// continues the running one (finished searches kept, running ones from
/// their last iteration, pending ones started) and goes on.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LocalProgress {
    /// Simulations of the swarm stage.
    pub swarm_evaluations: usize,
    /// Fine-step evaluations when the checkpoint was written.
    pub fine_evaluations: usize,
    /// Of which diverged.
    pub fine_diverged: usize,
    /// Finished batches in pipeline order (the search-step ones without
    /// residuals and Jacobians: only their results are used).
    pub batches: Vec<Batch>,
    /// The running batch.
    pub current: Option<Batch>,
}

/// A calibration's resumable state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// [`CHECKPOINT_SCHEMA`].
    pub schema: String,
    /// The problem and options it belongs to (see [`fingerprint`]).
    pub fingerprint: String,
    /// Stage and state.
    pub stage: Stage,
    /// Search-step evaluations when it was written.
    pub evaluations: usize,
    /// Of which diverged.
    pub diverged: usize,
    /// Generation (swarm) when it was written.
    pub generation: u64,
}

impl Checkpoint {
    /// CBOR bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, FitError> {
        let mut out = vec![];
        ciborium::into_writer(self, &mut out)
            .map_err(|e| FitError::Optimiser(format!("checkpoint not serialisable: {e}")))?;
        Ok(out)
    }

    /// From CBOR bytes (schema checked).
    pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint, FitError> {
        let c: Checkpoint = ciborium::from_reader(bytes)
            .map_err(|e| FitError::input("checkpoint", format!("not a collic checkpoint: {e}")))?;
        if c.schema != CHECKPOINT_SCHEMA {
            return Err(FitError::input(
                "checkpoint",
                format!("schema {:?}, expected {CHECKPOINT_SCHEMA:?}", c.schema),
            ));
        }
        Ok(c)
    }

    /// Every simulation done when it was written (search and fine step).
    pub fn total_evaluations(&self) -> usize {
        match &self.stage {
            Stage::Local { local, .. } => self.evaluations + local.fine_evaluations,
            Stage::Journal { swarm, entries, .. } => swarm.0 + entries.len(),
            _ => self.evaluations,
        }
    }

    /// Refuses a checkpoint of another problem or other options.
    pub fn check(&self, fingerprint: &str) -> Result<(), FitError> {
        if self.fingerprint != fingerprint {
            return Err(FitError::input(
                "checkpoint",
                "was written by a calibration with another problem, options or seed",
            ));
        }
        Ok(())
    }
}

/// Where checkpoints are written.
pub trait CheckpointSink: Send + Sync {
    /// Stores a serialised [`Checkpoint`] of `stage` written after
    /// `evaluations` evaluations (replacing the previous one). A failure is
    /// the sink's to report; the calibration goes on.
    fn save(&self, stage: &str, evaluations: usize, bytes: &[u8]);
}

/// Checkpointing of one calibration: where to write, what to resume from.
#[derive(Clone, Default)]
pub struct Checkpointing {
    /// Resume from this checkpoint (checked against the problem first).
    pub resume: Option<Checkpoint>,
    /// Write checkpoints here.
    pub sink: Option<Arc<dyn CheckpointSink>>,
}

/// The fingerprint of a calibration: its options (seed included), bounds
/// and objective size, as JSON text.
pub fn fingerprint(opts: &impl Serialize, bounds: &Bounds, points: usize) -> String {
    serde_json::json!({
        "options": opts,
        "lo": bounds.lo(),
        "hi": bounds.hi(),
        "points": points,
    })
    .to_string()
}

/// argmin's checkpointing hook over a [`CheckpointSink`].
struct Hook {
    sink: Option<Arc<dyn CheckpointSink>>,
    load: Mutex<Option<(Swarm, SwarmState)>>,
    fingerprint: String,
    evaluations: Arc<AtomicUsize>,
    diverged: Arc<AtomicUsize>,
}

impl ArgminCheckpoint<Swarm, SwarmState> for Hook {
    fn save(&self, solver: &Swarm, state: &SwarmState) -> Result<(), argmin::core::Error> {
        let Some(sink) = &self.sink else {
            return Ok(());
        };
        let c = Checkpoint {
            schema: CHECKPOINT_SCHEMA.into(),
            fingerprint: self.fingerprint.clone(),
            stage: Stage::Swarm {
                solver: solver.clone(),
                state: state.clone(),
            },
            evaluations: self.evaluations.load(Ordering::SeqCst),
            diverged: self.diverged.load(Ordering::SeqCst),
            generation: state.get_iter(),
        };
        let bytes = c
            .to_bytes()
            .map_err(|e| argmin::core::Error::msg(e.to_string()))?;
        sink.save("swarm", c.evaluations, &bytes);
        Ok(())
    }

    fn load(&self) -> Result<Option<(Swarm, SwarmState)>, argmin::core::Error> {
        Ok(self.load.lock().ok().and_then(|mut l| l.take()))
    }

    fn frequency(&self) -> CheckpointingFrequency {
        CheckpointingFrequency::Always
    }
}

/// What the swarm stage needs besides the optimiser settings.
pub(crate) struct SwarmRun<'a> {
    /// The (mapped) search evaluator.
    pub f: &'a dyn BatchCost,
    /// Counts of the search evaluator: (evaluations, diverged).
    pub counts: &'a (dyn Fn() -> (usize, usize) + Sync),
    /// The swarm's box (unit cube).
    pub bounds: &'a Bounds,
    /// Settings.
    pub opts: &'a PsoOptions,
    /// Seed.
    pub seed: u64,
    /// Clock of the calibration.
    pub start: Instant,
    /// Progress callback.
    pub progress: Option<&'a ProgressFn<'a>>,
    /// Fingerprint of the calibration.
    pub fingerprint: &'a str,
    /// Warm-start points (search coordinates) for the start design.
    pub seeds: Vec<Vec<f64>>,
}

/// How the swarm stage came about.
pub(crate) enum SwarmRestored {
    /// Run from its start.
    No,
    /// Continued from a mid-swarm checkpoint.
    MidSwarm,
    /// Taken whole from the checkpoint (`swarm_done` or `local`; with the
    /// local stages' progress for `local`).
    Whole(Option<LocalProgress>),
}

/// The swarm stage's result.
pub(crate) struct SwarmOutcome {
    /// The result (unit-cube coordinates).
    pub result: PsoResult,
    /// Simulations of the swarm stage.
    pub evaluations: usize,
    /// Whether (and how) it came from a checkpoint.
    pub restored: SwarmRestored,
}

/// Runs (or resumes, or skips after `swarm_done` / `local`) the swarm
/// stage with checkpoints after every generation and at its end. The
/// caller restores the evaluators' counts from `cp.resume` before.
pub(crate) fn swarm_stage(
    run: &SwarmRun<'_>,
    cp: Option<&Checkpointing>,
) -> Result<SwarmOutcome, FitError> {
    let resume = cp.and_then(|c| c.resume.clone());
    let sink = cp.and_then(|c| c.sink.clone());
    let resumed = resume.is_some();
    let loaded = match resume.map(|r| (r.evaluations, r.stage)) {
        Some((evaluations, Stage::SwarmDone { result })) => {
            return Ok(SwarmOutcome {
                result,
                evaluations,
                restored: SwarmRestored::Whole(None),
            })
        }
        Some((_, Stage::Local { result, local })) => {
            return Ok(SwarmOutcome {
                result,
                evaluations: local.swarm_evaluations,
                restored: SwarmRestored::Whole(Some(local)),
            })
        }
        Some((_, Stage::Journal { result, swarm, .. })) => {
            return Ok(SwarmOutcome {
                result,
                evaluations: swarm.0,
                restored: SwarmRestored::Whole(None),
            })
        }
        Some((_, Stage::Swarm { solver, state })) => Some((solver, state)),
        None => None,
    };
    let evaluations = Arc::new(AtomicUsize::new(0));
    let diverged = Arc::new(AtomicUsize::new(0));
    let (ev, dv) = (evaluations.clone(), diverged.clone());
    // Runs before the hook's save (inside the generation): the counts the
    // checkpoint carries are those after this generation.
    let tracked = |pr: &Progress<'_>| {
        let (e, d) = (run.counts)();
        ev.store(e, Ordering::SeqCst);
        dv.store(d, Ordering::SeqCst);
        if let Some(p) = run.progress {
            p(pr);
        }
    };
    let progress: Option<&ProgressFn<'_>> = if sink.is_some() {
        Some(&tracked as &ProgressFn<'_>)
    } else {
        run.progress
    };
    let swarm =
        Swarm::new(run.bounds.clone(), run.opts.clone(), run.seed)?.with_seeds(run.seeds.clone());
    let max_iters = swarm.max_iters();
    let oracle = Oracle {
        f: run.f,
        progress,
        start: run.start,
    };
    let hook = Hook {
        sink: sink.clone(),
        load: Mutex::new(loaded),
        fingerprint: run.fingerprint.to_string(),
        evaluations: evaluations.clone(),
        diverged: diverged.clone(),
    };
    let res = Executor::new(oracle, swarm)
        .configure(|s: SwarmState| s.max_iters(max_iters))
        .checkpointing(hook)
        .ctrlc(false)
        .run()
        .map_err(|e| FitError::Optimiser(format!("{e:#}")))?;
    let (swarm, state) = (res.solver, res.state);
    let stop =
        Stop::from_termination(state.get_termination_status()).unwrap_or(Stop::MaxGenerations);
    let best = state
        .get_best_param()
        .map(|p| (p.best_position.clone(), p.best_cost))
        .or_else(|| {
            swarm
                .history()
                .last()
                .map(|g| (g.best_position.clone(), g.best_cost))
        })
        .ok_or_else(|| FitError::Optimiser("the swarm kept no best point".into()))?;
    let result = PsoResult {
        best: best.0,
        best_cost: best.1,
        generations: swarm.history().to_vec(),
        stop,
    };
    if let Some(sink) = &sink {
        if stop != Stop::Cancelled {
            let (e, d) = (run.counts)();
            let c = Checkpoint {
                schema: CHECKPOINT_SCHEMA.into(),
                fingerprint: run.fingerprint.to_string(),
                stage: Stage::SwarmDone {
                    result: result.clone(),
                },
                evaluations: e,
                diverged: d,
                generation: state.get_iter(),
            };
            sink.save("swarm_done", e, &c.to_bytes()?);
        }
    }
    Ok(SwarmOutcome {
        result,
        evaluations: (run.counts)().0,
        restored: if resumed {
            SwarmRestored::MidSwarm
        } else {
            SwarmRestored::No
        },
    })
}

/// How a batch of the local stages starts.
pub(crate) enum BatchStart {
    /// Finished before the checkpoint: its results (nothing to run).
    Replayed(Vec<LmResult>),
    /// To run: the slots (all pending unless resumed), and whether it was
    /// resumed from the checkpoint's running batch.
    Run(Vec<SearchSlot>, bool),
}

/// Checkpoints of the Levenberg–Marquardt stages: a [`Stage::Local`]
/// checkpoint after every iteration of every search and after every
/// batch, and the replay of a resumed one.
pub(crate) struct LocalCheckpoints {
    sink: Option<Arc<dyn CheckpointSink>>,
    fingerprint: String,
    swarm: PsoResult,
    progress: Mutex<LocalProgress>,
    /// Finished batches of the resumed checkpoint still to replay, then its
    /// running batch.
    replay: Mutex<(std::collections::VecDeque<Batch>, Option<Batch>)>,
    /// The resumed checkpoint's simulations (all stages).
    resumed_at: Option<usize>,
}

impl LocalCheckpoints {
    /// For a run whose swarm gave `swarm` (unit-cube coordinates) after
    /// `swarm_evaluations`; `resume`: the progress of a `local` checkpoint
    /// and its simulations (all stages).
    pub(crate) fn new(
        sink: Option<Arc<dyn CheckpointSink>>,
        fingerprint: &str,
        swarm: PsoResult,
        swarm_evaluations: usize,
        resume: Option<(LocalProgress, usize)>,
    ) -> Arc<LocalCheckpoints> {
        let resumed_at = resume.as_ref().map(|r| r.1);
        let (replay, progress) = match resume.map(|r| r.0) {
            Some(r) => (
                (r.batches.iter().cloned().collect(), r.current.clone()),
                LocalProgress { current: None, ..r },
            ),
            None => (
                (Default::default(), None),
                LocalProgress {
                    swarm_evaluations,
                    ..Default::default()
                },
            ),
        };
        Arc::new(LocalCheckpoints {
            sink,
            fingerprint: fingerprint.to_string(),
            swarm,
            progress: Mutex::new(progress),
            replay: Mutex::new(replay),
            resumed_at,
        })
    }

    /// The resumed checkpoint's simulations (all stages), when resumed.
    pub(crate) fn resumed_at(&self) -> Option<usize> {
        self.resumed_at
    }

    /// Starts the next batch: `n` searches of `stage` (`fine`: at the fine
    /// step); `search` / `fine_counts` the evaluators' (evaluations,
    /// diverged) now. A batch the checkpoint finished is replayed; one it
    /// was running is continued. Refuses a checkpoint whose batches do
    /// not match the run (another pipeline).
    pub(crate) fn begin(
        &self,
        stage: &str,
        fine: bool,
        n: usize,
        search: (usize, usize),
        fine_counts: (usize, usize),
    ) -> Result<BatchStart, FitError> {
        let mismatch = |b: &Batch| {
            FitError::input(
                "checkpoint",
                format!(
                    "its local stage {:?} with {} searches does not match this run's {stage:?} with {n}",
                    b.stage,
                    b.slots.len()
                ),
            )
        };
        let mut replay = self
            .replay
            .lock()
            .map_err(|_| FitError::Optimiser("checkpoint lock poisoned".into()))?;
        let mut progress = self
            .progress
            .lock()
            .map_err(|_| FitError::Optimiser("checkpoint lock poisoned".into()))?;
        if let Some(b) = replay.0.pop_front() {
            if b.stage != stage || b.slots.len() != n || b.fine != fine {
                return Err(mismatch(&b));
            }
            let mut out = vec![];
            for s in b.slots {
                match s {
                    SearchSlot::Done { result } => out.push(result),
                    _ => {
                        return Err(FitError::input(
                            "checkpoint",
                            "a finished batch has a search that did not finish",
                        ))
                    }
                }
            }
            return Ok(BatchStart::Replayed(out));
        }
        if let Some(b) = replay.1.take() {
            if b.stage != stage || b.slots.len() != n || b.fine != fine {
                return Err(mismatch(&b));
            }
            let slots = b.slots.clone();
            progress.current = Some(b);
            return Ok(BatchStart::Run(slots, true));
        }
        progress.current = Some(Batch {
            stage: stage.to_string(),
            fine,
            search_base: search,
            fine_base: fine_counts,
            slots: vec![SearchSlot::Pending; n],
            end: None,
        });
        Ok(BatchStart::Run(vec![SearchSlot::Pending; n], false))
    }

    /// The checkpointing hook of search `k` of the running batch, resuming
    /// from `resume`.
    pub(crate) fn hook(self: &Arc<Self>, k: usize, resume: Option<(Lm, LmState)>) -> LmCheckpoint {
        let me = self.clone();
        LmCheckpoint {
            resume,
            save: Arc::new(move |solver: &Lm, state: &LmState| {
                let Ok(mut p) = me.progress.lock() else {
                    return;
                };
                if let Some(slot) = p.current.as_mut().and_then(|b| b.slots.get_mut(k)) {
                    *slot = SearchSlot::Running {
                        solver: solver.clone(),
                        state: lean_state(state),
                    };
                }
                me.write(&mut p);
            }),
        }
    }

    /// Search `k` of the running batch finished with `result` (kept for the
    /// next checkpoint; a cancelled search is not).
    pub(crate) fn done(&self, k: usize, result: &LmResult) {
        if result.result.stop == Stop::Cancelled {
            return;
        }
        if let Ok(mut p) = self.progress.lock() {
            if let Some(slot) = p.current.as_mut().and_then(|b| b.slots.get_mut(k)) {
                *slot = SearchSlot::Done {
                    result: result.clone(),
                };
            }
        }
    }

    /// The running batch finished (not cancelled) with the evaluators'
    /// (evaluations, diverged) at `search` and `fine`: kept (the
    /// search-step ones without residuals and Jacobians), checkpoint
    /// written.
    pub(crate) fn finish(
        &self,
        results: &[LmResult],
        search: (usize, usize),
        fine: (usize, usize),
    ) {
        let Ok(mut p) = self.progress.lock() else {
            return;
        };
        let Some(mut b) = p.current.take() else {
            return;
        };
        b.slots = results
            .iter()
            .map(|r| SearchSlot::Done {
                result: if b.fine {
                    r.clone()
                } else {
                    LmResult {
                        result: r.result.clone(),
                        residuals: vec![],
                        jacobian: None,
                    }
                },
            })
            .collect();
        b.end = Some((search, fine));
        p.fine_evaluations = fine.0;
        p.fine_diverged = fine.1;
        p.batches.push(b);
        self.write(&mut p);
    }

    /// Writes the checkpoint of `p` (the progress lock held, so checkpoints
    /// are written in order).
    fn write(&self, p: &mut LocalProgress) {
        let Some(sink) = &self.sink else {
            return;
        };
        let last = p.current.as_ref().or(p.batches.last());
        let (search, fine) = match last {
            Some(b) => b.counts(),
            None => ((p.swarm_evaluations, 0), (0, 0)),
        };
        let stage = last
            .map(|b| b.stage.clone())
            .unwrap_or_else(|| "local".into());
        p.fine_evaluations = fine.0;
        p.fine_diverged = fine.1;
        let c = Checkpoint {
            schema: CHECKPOINT_SCHEMA.into(),
            fingerprint: self.fingerprint.clone(),
            stage: Stage::Local {
                result: self.swarm.clone(),
                local: p.clone(),
            },
            evaluations: search.0,
            diverged: search.1,
            generation: 0,
        };
        if let Ok(bytes) = c.to_bytes() {
            sink.save(&stage, search.0 + fine.0, &bytes);
        }
    }
}

/// Simulations between two [`Stage::Journal`] checkpoints (and at every
/// stage change): a killed attempt loses at most this many, plus the
/// parallel batch that was running.
pub const JOURNAL_EVERY: usize = 4;

/// Journal source of the search-step evaluator.
pub(crate) const SOURCE_SEARCH: u32 = 0;
/// Journal source of the fine-step evaluator.
pub(crate) const SOURCE_FINE: u32 = 1;
/// Journal source of pass `i`'s corrected search-step model of the output
/// space mapping: `SOURCE_MAPPED + i`.
pub(crate) const SOURCE_MAPPED: u32 = 100;
/// Journal source of the reflex's smoothing-width continuation at its
/// `k`-th width: `SOURCE_NARROW + k`.
pub(crate) const SOURCE_NARROW: u32 = 300;
/// Journal source of the reflex's smoothed fine-step Levenberg–Marquardt
/// (`fine_smoothing`).
pub(crate) const SOURCE_FINE_SMOOTHED: u32 = 400;
/// Journal source of the reflex's restart round at its `k`-th smoothed
/// fine-step width: `SOURCE_RESTART + k`.
pub(crate) const SOURCE_RESTART: u32 = 500;
/// Journal source of the signals at pass `i`'s anchor of the output space
/// mapping: `SOURCE_ANCHOR + 2 i` (fine step), `+ 1` (search step).
pub(crate) const SOURCE_ANCHOR: u32 = 200;

/// The journal of the local stages that are not Levenberg–Marquardt
/// batches (see the module docs): every simulation they run is recorded
/// (point, outcome) and written as a [`Stage::Journal`] checkpoint every
/// [`JOURNAL_EVERY`] simulations and at every stage change. These stages
/// are deterministic given the swarm's result, so a resumed run repeats
/// them and takes every simulation the journal holds from it instead of
/// simulating: the same result, bit for bit, and the same counts (a
/// replayed simulation counts as the simulation the earlier attempt ran).
pub(crate) struct Journal {
    sink: Option<Arc<dyn CheckpointSink>>,
    fingerprint: String,
    swarm: PsoResult,
    swarm_counts: (usize, usize),
    inner: Mutex<JournalLog>,
    replay: std::collections::HashMap<(u32, u8, Vec<u64>), (bool, Outcome)>,
    hits: AtomicUsize,
    resumed_at: Option<usize>,
}

struct JournalLog {
    entries: Vec<Entry>,
    stage: String,
    written: usize,
}

impl Journal {
    /// For a run whose swarm gave `swarm` (unit-cube coordinates) with
    /// the search-step counts `swarm_counts`; `resume`: the entries of a
    /// [`Stage::Journal`] checkpoint and its simulations.
    pub(crate) fn new(
        sink: Option<Arc<dyn CheckpointSink>>,
        fingerprint: &str,
        swarm: PsoResult,
        swarm_counts: (usize, usize),
        resume: Option<(Vec<Entry>, usize)>,
    ) -> Arc<Journal> {
        let resumed_at = resume.as_ref().map(|r| r.1);
        let entries = resume.map(|r| r.0).unwrap_or_default();
        let replay = entries
            .iter()
            .map(|e| {
                (
                    (
                        e.source,
                        e.outcome.kind(),
                        e.x.iter().map(|v| v.to_bits()).collect(),
                    ),
                    (e.diverged, e.outcome.clone()),
                )
            })
            .collect();
        Arc::new(Journal {
            sink,
            fingerprint: fingerprint.to_string(),
            swarm,
            swarm_counts,
            inner: Mutex::new(JournalLog {
                written: entries.len(),
                entries,
                stage: "local".into(),
            }),
            replay,
            hits: AtomicUsize::new(0),
            resumed_at,
        })
    }

    /// The resumed checkpoint's simulations (all stages), when resumed.
    pub(crate) fn resumed_at(&self) -> Option<usize> {
        self.resumed_at
    }

    /// Simulations taken from the resumed checkpoint so far.
    pub(crate) fn hits(&self) -> usize {
        self.hits.load(Ordering::SeqCst)
    }

    /// Simulations in the journal (the resumed checkpoint's and this
    /// run's).
    pub(crate) fn recorded(&self) -> usize {
        self.inner.lock().map(|l| l.entries.len()).unwrap_or(0)
    }

    /// What the resumed checkpoint recorded for `x` from `source` as an
    /// outcome of `kind` ([`Outcome::kind`]): (diverged, outcome), counted
    /// as a hit.
    pub(crate) fn lookup(&self, source: u32, kind: u8, x: &[f64]) -> Option<(bool, Outcome)> {
        if self.replay.is_empty() {
            return None;
        }
        let key = (
            source,
            kind,
            x.iter().map(|v| v.to_bits()).collect::<Vec<u64>>(),
        );
        let got = self.replay.get(&key).cloned();
        if got.is_some() {
            self.hits.fetch_add(1, Ordering::SeqCst);
        }
        got
    }

    /// Records a simulation; writes a checkpoint every [`JOURNAL_EVERY`].
    pub(crate) fn record(&self, source: u32, x: &[f64], diverged: bool, outcome: Outcome) {
        let Ok(mut log) = self.inner.lock() else {
            return;
        };
        log.entries.push(Entry {
            source,
            x: x.to_vec(),
            diverged,
            outcome,
        });
        if log.entries.len() >= log.written + JOURNAL_EVERY {
            self.write(&mut log);
        }
    }

    /// Signals at `x` from `source` (the anchors of the output space
    /// mapping): from the resumed checkpoint, or `run` and recorded.
    pub(crate) fn signals(
        &self,
        source: u32,
        x: &[f64],
        run: impl FnOnce() -> Result<Signals, FitError>,
    ) -> Result<Signals, FitError> {
        if let Some((_, Outcome::Signals(s))) = self.lookup(source, 2, x) {
            return s.ok_or_else(|| {
                FitError::Optimiser("the simulation failed (as recorded in the checkpoint)".into())
            });
        }
        let r = run();
        self.record(
            source,
            x,
            r.is_err(),
            Outcome::Signals(r.as_ref().ok().cloned()),
        );
        r
    }

    /// The stage `name` starts: what the last one recorded is written.
    pub(crate) fn stage(&self, name: &str) {
        let Ok(mut log) = self.inner.lock() else {
            return;
        };
        if log.entries.len() > log.written {
            self.write(&mut log);
        }
        log.stage = name.to_string();
    }

    /// Writes the checkpoint (the log's lock held: written in order).
    fn write(&self, log: &mut JournalLog) {
        log.written = log.entries.len();
        let Some(sink) = &self.sink else {
            return;
        };
        let diverged = log.entries.iter().filter(|e| e.diverged).count();
        let c = Checkpoint {
            schema: CHECKPOINT_SCHEMA.into(),
            fingerprint: self.fingerprint.clone(),
            stage: Stage::Journal {
                result: self.swarm.clone(),
                swarm: self.swarm_counts,
                stage: log.stage.clone(),
                entries: log.entries.clone(),
            },
            evaluations: self.swarm_counts.0 + log.entries.len(),
            diverged: self.swarm_counts.1 + diverged,
            generation: 0,
        };
        if let Ok(bytes) = c.to_bytes() {
            sink.save(&log.stage, c.evaluations, &bytes);
        }
    }
}
