//! `collic-store`: the SQLite store of the collic calibration service.
//!
//! The main type is [`Store`], a cheap-to-clone handle on a pooled SQLite
//! database (WAL mode, foreign keys on). [`Store::open`] creates the file when
//! missing and applies the embedded migrations from the workspace's
//! `migrations/` folder, the only source of the schema: a database whose
//! applied migrations differ from the embedded ones is refused.
//!
//! It holds subjects, raw trace uploads (with their SHA-256), calibration jobs,
//! parameter sets, swarm history and (for a later issue) cluster runs. The
//! `calibration_jobs` table is also a durable queue with leases:
//!
//! - [`Store::submit_job`] inserts a queued job (and its subject and trace) in one
//!   transaction, honouring an idempotency key;
//! - [`Store::claim`] atomically leases the oldest runnable job (queued, or running
//!   with an expired lease and attempts left) with one `UPDATE ... RETURNING`;
//! - [`Store::heartbeat`] extends the lease and reports a cancel request;
//! - [`Store::recover_expired`] re-queues jobs whose lease expired (attempts are
//!   kept; a job that used all its attempts fails);
//! - [`Store::finish`] writes the outcome (and, on success, the parameter set) in
//!   one transaction guarded on the lease owner, so a job's result is stored
//!   exactly once even when a presumed-dead worker comes back.
//!
//! The store knows nothing about simulation internals: configs, progress events
//! and parameter values are JSON documents to it.
//!
//! ```no_run
//! # async fn demo() -> Result<(), collic_store::StoreError> {
//! use collic_store::{NewJob, NewTrace, Store, TraceFormat};
//! let store = Store::open("collic.db".as_ref()).await?;
//! let submitted = store
//!     .submit_job(NewJob {
//!         subject_id: "s01".into(),
//!         trace: NewTrace { format: TraceFormat::Csv, filename: None, raw: b"time_s,x_m\n0,0\n".to_vec() },
//!         controller: "pd".into(),
//!         config: serde_json::json!({"subject": "s01", "controller": "pd"}),
//!         idempotency_key: None,
//!         request_sha256: None,
//!         max_attempts: 3,
//!     })
//!     .await?;
//! let lease = store.claim("worker-1", std::time::Duration::from_secs(30)).await?;
//! # let _ = (submitted, lease);
//! # Ok(()) }
//! ```
#![deny(missing_docs)]

mod clusters;
mod types;

use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde_json::Value;
use sha2::{Digest, Sha256};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{FromRow, SqlitePool};

pub use clusters::{ClusterRun, NewClusterRun, ParameterSetQuery};
pub use types::*;

/// The database driver's error type (re-exported for callers matching on it).
pub use sqlx::Error as SqlxError;

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database failed (I/O, constraint, busy beyond the timeout).
    #[error("database error: {0}")]
    Database(#[from] sqlx::Error),
    /// The migrations could not be applied, or the database's schema differs
    /// from the embedded migrations.
    #[error("migration error: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// No such row.
    #[error("{what} {id} not found")]
    NotFound {
        /// Kind of object (`job`, `subject`, ...).
        what: &'static str,
        /// Its id.
        id: String,
    },
    /// The idempotency key was used before with a different request.
    #[error("idempotency key {key} was used with a different request (job {job_id})")]
    IdempotencyConflict {
        /// The key.
        key: String,
        /// The job created by the first request.
        job_id: String,
    },
    /// The caller no longer holds the job's lease (it expired and the job was
    /// re-queued or claimed elsewhere, or the job already finished).
    #[error("lease on job {job_id} lost")]
    LeaseLost {
        /// The job.
        job_id: String,
    },
    /// The job is already in a final state.
    #[error("job {job_id} already {status}")]
    AlreadyFinished {
        /// The job.
        job_id: String,
        /// Its final status.
        status: JobStatus,
    },
    /// A stored value could not be decoded (corrupt JSON, unknown status).
    #[error("corrupt stored value in {column}: {reason}")]
    Corrupt {
        /// Column.
        column: &'static str,
        /// What was wrong.
        reason: String,
    },
}

/// Result alias of the store.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// Current time in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest.iter() {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

fn new_id() -> String {
    uuid::Uuid::new_v4().to_string()
}

fn to_json_text(v: &Value) -> String {
    v.to_string()
}

fn parse_json(column: &'static str, text: &str) -> Result<Value> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt {
        column,
        reason: e.to_string(),
    })
}

fn parse_json_opt(column: &'static str, text: Option<String>) -> Result<Option<Value>> {
    text.map(|t| parse_json(column, &t)).transpose()
}

/// Handle on the database: cheap to clone, safe to share between threads.
#[derive(Clone, Debug)]
pub struct Store {
    pool: SqlitePool,
}

macro_rules! job_select {
    ($tail:literal) => {
        concat!(
            "SELECT j.id, j.subject_id, j.trace_id, j.controller, j.config, j.status, j.progress, \
             j.error, j.idempotency_key, j.lease_owner, j.lease_expires_at, j.attempts, j.max_attempts, \
             j.cancel_requested, j.created_at, j.started_at, j.finished_at, j.updated_at, \
             (SELECT p.id FROM parameter_sets p WHERE p.job_id = j.id) AS parameter_set_id \
             FROM calibration_jobs j ",
            $tail
        )
    };
}

macro_rules! pset_select {
    ($tail:literal) => {
        concat!(
            "SELECT id, subject_id, job_id, source, controller, parameters, cost, ratings, \
             uncertainty, model_id, model_version, seed, collic_version, provenance, created_at \
             FROM parameter_sets ",
            $tail
        )
    };
}

impl Store {
    /// Opens (creating when missing) the SQLite database at `path`, in WAL mode,
    /// and applies the embedded migrations.
    pub async fn open(path: &Path) -> Result<Self> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        Self::open_with(options).await
    }

    /// Opens a database from an `sqlite:` URL (e.g. `sqlite:collic.db`).
    pub async fn open_url(url: &str) -> Result<Self> {
        let options = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        Self::open_with(options).await
    }

    async fn open_with(options: SqliteConnectOptions) -> Result<Self> {
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await?;
        sqlx::migrate!("../../migrations").run(&pool).await?;
        Ok(Self { pool })
    }

    /// The underlying pool (for health checks and advanced queries).
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Runs a trivial query: `Ok` when the database answers.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// Closes the pool (waits for connections to be returned).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    // ---------------------------------------------------------------- jobs

    /// Inserts a queued job with its subject (created when missing) and trace
    /// (deduplicated by subject and SHA-256), in one transaction.
    ///
    /// With an idempotency key already used by the same request (same
    /// `request_sha256`), returns the existing job as [`Submitted::Existing`];
    /// with a different request, [`StoreError::IdempotencyConflict`].
    pub async fn submit_job(&self, job: NewJob) -> Result<Submitted> {
        if let Some(key) = &job.idempotency_key {
            if let Some(existing) = self.job_by_idempotency_key(key).await? {
                return self.idempotent_match(key, existing, &job).await;
            }
        }
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        sqlx::query(
            "INSERT INTO subjects (id, created_at) VALUES (?1, ?2) ON CONFLICT(id) DO NOTHING",
        )
        .bind(&job.subject_id)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        let trace_id = insert_trace(&mut tx, &job.subject_id, &job.trace, now).await?;
        let id = new_id();
        let inserted = sqlx::query(
            "INSERT INTO calibration_jobs (id, subject_id, trace_id, controller, config, status, \
             idempotency_key, request_sha256, max_attempts, created_at, updated_at) \
             VALUES (?1, ?2, ?3, ?4, ?5, 'queued', ?6, ?7, ?8, ?9, ?9)",
        )
        .bind(&id)
        .bind(&job.subject_id)
        .bind(&trace_id)
        .bind(&job.controller)
        .bind(to_json_text(&job.config))
        .bind(&job.idempotency_key)
        .bind(&job.request_sha256)
        .bind(i64::from(job.max_attempts.max(1)))
        .bind(now)
        .execute(&mut *tx)
        .await;
        match inserted {
            Ok(_) => {}
            Err(sqlx::Error::Database(e))
                if e.is_unique_violation() && job.idempotency_key.is_some() =>
            {
                // A concurrent request with the same key won the race.
                drop(tx);
                let key = job.idempotency_key.clone().unwrap_or_default();
                let existing = self.job_by_idempotency_key(&key).await?.ok_or_else(|| {
                    StoreError::NotFound {
                        what: "job",
                        id: key.clone(),
                    }
                })?;
                return self.idempotent_match(&key, existing, &job).await;
            }
            Err(e) => return Err(e.into()),
        }
        tx.commit().await?;
        Ok(Submitted::Created(self.job(&id).await?))
    }

    async fn idempotent_match(
        &self,
        key: &str,
        existing: (Job, Option<String>),
        job: &NewJob,
    ) -> Result<Submitted> {
        let (existing, hash) = existing;
        if hash == job.request_sha256 {
            Ok(Submitted::Existing(existing))
        } else {
            Err(StoreError::IdempotencyConflict {
                key: key.to_string(),
                job_id: existing.id,
            })
        }
    }

    async fn job_by_idempotency_key(&self, key: &str) -> Result<Option<(Job, Option<String>)>> {
        let row: Option<(String, Option<String>)> = sqlx::query_as(
            "SELECT id, request_sha256 FROM calibration_jobs WHERE idempotency_key = ?1",
        )
        .bind(key)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            Some((id, hash)) => Ok(Some((self.job(&id).await?, hash))),
            None => Ok(None),
        }
    }

    /// The job with this id.
    pub async fn job(&self, id: &str) -> Result<Job> {
        let row: Option<JobRow> = sqlx::query_as(job_select!("WHERE j.id = ?1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.ok_or_else(|| StoreError::NotFound {
            what: "job",
            id: id.to_string(),
        })?
        .into_job()
    }

    /// Jobs matching `filter`, newest first, with the total count.
    pub async fn list_jobs(&self, filter: &JobFilter) -> Result<Page<Job>> {
        let status = filter.status.map(|s| s.as_str());
        let rows: Vec<JobRow> = sqlx::query_as(job_select!(
            "WHERE (?1 IS NULL OR j.subject_id = ?1) AND (?2 IS NULL OR j.status = ?2) \
             AND (?3 IS NULL OR j.controller = ?3) ORDER BY j.created_at DESC, j.id DESC LIMIT ?4 OFFSET ?5"
        ))
        .bind(&filter.subject)
        .bind(status)
        .bind(&filter.controller)
        .bind(filter.limit)
        .bind(filter.offset)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM calibration_jobs j WHERE (?1 IS NULL OR j.subject_id = ?1) \
             AND (?2 IS NULL OR j.status = ?2) AND (?3 IS NULL OR j.controller = ?3)",
        )
        .bind(&filter.subject)
        .bind(status)
        .bind(&filter.controller)
        .fetch_one(&self.pool)
        .await?;
        Ok(Page {
            items: rows
                .into_iter()
                .map(JobRow::into_job)
                .collect::<Result<_>>()?,
            total,
            limit: filter.limit,
            offset: filter.offset,
        })
    }

    /// Number of jobs in each status (every status listed, zero included).
    pub async fn job_counts(&self) -> Result<Vec<(JobStatus, i64)>> {
        let rows: Vec<(String, i64)> =
            sqlx::query_as("SELECT status, COUNT(*) FROM calibration_jobs GROUP BY status")
                .fetch_all(&self.pool)
                .await?;
        Ok(JobStatus::ALL
            .iter()
            .map(|s| {
                let n = rows
                    .iter()
                    .find(|(name, _)| name == s.as_str())
                    .map(|r| r.1)
                    .unwrap_or(0);
                (*s, n)
            })
            .collect())
    }

    /// Atomically leases the oldest runnable job to `owner` for `lease`: a queued
    /// job, or a running one whose lease expired and which has attempts left.
    /// Increments `attempts`. `None` when nothing is runnable.
    pub async fn claim(&self, owner: &str, lease: Duration) -> Result<Option<Lease>> {
        let now = now_ms();
        let expires = now + lease.as_millis() as i64;
        let row: Option<(String, i64)> = sqlx::query_as(
            "UPDATE calibration_jobs SET status = 'running', lease_owner = ?1, lease_expires_at = ?2, \
             attempts = attempts + 1, started_at = COALESCE(started_at, ?3), updated_at = ?3 \
             WHERE id = (SELECT id FROM calibration_jobs \
                         WHERE cancel_requested = 0 AND attempts < max_attempts \
                           AND (status = 'queued' OR (status = 'running' AND lease_expires_at < ?3)) \
                         ORDER BY created_at, id LIMIT 1) \
               AND cancel_requested = 0 AND attempts < max_attempts \
               AND (status = 'queued' OR (status = 'running' AND lease_expires_at < ?3)) \
             RETURNING id, attempts",
        )
        .bind(owner)
        .bind(expires)
        .bind(now)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            None => Ok(None),
            Some((id, attempt)) => {
                let job = self.job(&id).await?;
                Ok(Some(Lease {
                    job,
                    owner: owner.to_string(),
                    attempt,
                }))
            }
        }
    }

    /// Extends the lease of `owner` on `job_id` to now + `lease`. Reports whether
    /// a cancel was requested; [`StoreError::LeaseLost`] when `owner` no longer
    /// holds the job.
    pub async fn heartbeat(&self, job_id: &str, owner: &str, lease: Duration) -> Result<Heartbeat> {
        let now = now_ms();
        let row: Option<(i64,)> = sqlx::query_as(
            "UPDATE calibration_jobs SET lease_expires_at = ?1, updated_at = updated_at \
             WHERE id = ?2 AND status = 'running' AND lease_owner = ?3 RETURNING cancel_requested",
        )
        .bind(now + lease.as_millis() as i64)
        .bind(job_id)
        .bind(owner)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            Some((cancel,)) => Ok(Heartbeat {
                cancel_requested: cancel != 0,
            }),
            None => Err(StoreError::LeaseLost {
                job_id: job_id.to_string(),
            }),
        }
    }

    /// Stores the latest progress event of a leased job; an event with an
    /// integer `iteration` field is also appended to the swarm history of this
    /// attempt (its `best_cost` number, when present, is indexed).
    pub async fn record_progress(&self, lease: &LeaseRef<'_>, progress: &Value) -> Result<()> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let updated = sqlx::query(
            "UPDATE calibration_jobs SET progress = ?1, updated_at = ?2 \
             WHERE id = ?3 AND status = 'running' AND lease_owner = ?4",
        )
        .bind(to_json_text(progress))
        .bind(now)
        .bind(lease.job_id)
        .bind(lease.owner)
        .execute(&mut *tx)
        .await?;
        if updated.rows_affected() != 1 {
            return Err(StoreError::LeaseLost {
                job_id: lease.job_id.to_string(),
            });
        }
        if let Some(iteration) = progress.get("iteration").and_then(Value::as_i64) {
            let best = progress
                .get("best_cost")
                .and_then(Value::as_f64)
                .filter(|c| c.is_finite());
            sqlx::query(
                "INSERT INTO swarm_history (job_id, attempt, iteration, best_cost, entry, created_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6) ON CONFLICT(job_id, attempt, iteration) DO UPDATE \
                 SET best_cost = excluded.best_cost, entry = excluded.entry, created_at = excluded.created_at",
            )
            .bind(lease.job_id)
            .bind(lease.attempt)
            .bind(iteration)
            .bind(best)
            .bind(to_json_text(progress))
            .bind(now)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Writes the job's outcome exactly once: status, error and (on success)
    /// the parameter set in one transaction, guarded on `lease.owner` still
    /// holding a running job. Returns the finished job.
    pub async fn finish(&self, lease: &LeaseRef<'_>, outcome: JobOutcome) -> Result<Job> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let (status, error) = match &outcome {
            JobOutcome::Succeeded(_) => (JobStatus::Succeeded, None),
            JobOutcome::Failed(e) => (JobStatus::Failed, Some(to_json_text(e))),
            JobOutcome::Cancelled => (JobStatus::Cancelled, None),
        };
        let updated = sqlx::query(
            "UPDATE calibration_jobs SET status = ?1, error = ?2, lease_owner = NULL, \
             lease_expires_at = NULL, finished_at = ?3, updated_at = ?3 \
             WHERE id = ?4 AND status = 'running' AND lease_owner = ?5",
        )
        .bind(status.as_str())
        .bind(error)
        .bind(now)
        .bind(lease.job_id)
        .bind(lease.owner)
        .execute(&mut *tx)
        .await?;
        if updated.rows_affected() != 1 {
            return Err(StoreError::LeaseLost {
                job_id: lease.job_id.to_string(),
            });
        }
        if let JobOutcome::Succeeded(set) = &outcome {
            let (subject_id,): (String,) =
                sqlx::query_as("SELECT subject_id FROM calibration_jobs WHERE id = ?1")
                    .bind(lease.job_id)
                    .fetch_one(&mut *tx)
                    .await?;
            insert_parameter_set(
                &mut tx,
                set,
                Some(&subject_id),
                Some(lease.job_id),
                "calibration",
                now,
            )
            .await?;
        }
        tx.commit().await?;
        self.job(lease.job_id).await
    }

    /// Gives a leased job back to the queue at once (graceful shutdown): the
    /// interrupted attempt is not counted. [`StoreError::LeaseLost`] when
    /// `lease.owner` no longer holds it.
    pub async fn release(&self, lease: &LeaseRef<'_>) -> Result<()> {
        let released = sqlx::query(
            "UPDATE calibration_jobs SET status = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
             attempts = MAX(attempts - 1, 0), updated_at = ?1 \
             WHERE id = ?2 AND status = 'running' AND lease_owner = ?3",
        )
        .bind(now_ms())
        .bind(lease.job_id)
        .bind(lease.owner)
        .execute(&self.pool)
        .await?;
        if released.rows_affected() == 1 {
            Ok(())
        } else {
            Err(StoreError::LeaseLost {
                job_id: lease.job_id.to_string(),
            })
        }
    }

    /// Cancels a job: a queued job becomes `cancelled` at once; for a running
    /// job a cancel is requested (its worker sees it on its next heartbeat and
    /// finishes it as `cancelled`). [`StoreError::AlreadyFinished`] for a job
    /// in a final state.
    pub async fn cancel(&self, job_id: &str) -> Result<Job> {
        let now = now_ms();
        let queued = sqlx::query(
            "UPDATE calibration_jobs SET status = 'cancelled', cancel_requested = 1, finished_at = ?1, \
             updated_at = ?1 WHERE id = ?2 AND status = 'queued'",
        )
        .bind(now)
        .bind(job_id)
        .execute(&self.pool)
        .await?;
        if queued.rows_affected() == 0 {
            sqlx::query(
                "UPDATE calibration_jobs SET cancel_requested = 1, updated_at = ?1 \
                 WHERE id = ?2 AND status = 'running'",
            )
            .bind(now)
            .bind(job_id)
            .execute(&self.pool)
            .await?;
        }
        let job = self.job(job_id).await?;
        match job.status {
            JobStatus::Succeeded | JobStatus::Failed => Err(StoreError::AlreadyFinished {
                job_id: job.id,
                status: job.status,
            }),
            JobStatus::Cancelled if queued.rows_affected() == 0 => {
                Err(StoreError::AlreadyFinished {
                    job_id: job.id,
                    status: job.status,
                })
            }
            _ => Ok(job),
        }
    }

    /// Deals with running jobs whose lease expired before `now_ms`: re-queues
    /// those with attempts left (attempt count kept), fails those without, and
    /// cancels those with a pending cancel request. Call on start and
    /// periodically.
    pub async fn recover_expired(&self, now_ms: i64) -> Result<Recovered> {
        let mut tx = self.pool.begin().await?;
        let cancelled = sqlx::query(
            "UPDATE calibration_jobs SET status = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, \
             finished_at = ?1, updated_at = ?1 \
             WHERE status = 'running' AND lease_expires_at < ?1 AND cancel_requested = 1",
        )
        .bind(now_ms)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        let failed = sqlx::query(
            "UPDATE calibration_jobs SET status = 'failed', lease_owner = NULL, lease_expires_at = NULL, \
             error = json_object('code', 'attempts_exhausted', 'message', \
                'the job lost its worker ' || attempts || ' times (lease expired); giving up'), \
             finished_at = ?1, updated_at = ?1 \
             WHERE status = 'running' AND lease_expires_at < ?1 AND attempts >= max_attempts",
        )
        .bind(now_ms)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        let requeued = sqlx::query(
            "UPDATE calibration_jobs SET status = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
             updated_at = ?1 WHERE status = 'running' AND lease_expires_at < ?1",
        )
        .bind(now_ms)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(Recovered {
            requeued,
            failed,
            cancelled,
        })
    }

    /// The swarm history of a job, by attempt then iteration.
    pub async fn history(&self, job_id: &str) -> Result<Vec<HistoryEntry>> {
        self.job(job_id).await?;
        let rows: Vec<(i64, i64, Option<f64>, String, i64)> = sqlx::query_as(
            "SELECT attempt, iteration, best_cost, entry, created_at FROM swarm_history \
             WHERE job_id = ?1 ORDER BY attempt, iteration",
        )
        .bind(job_id)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|(attempt, iteration, best_cost, entry, created_at)| {
                Ok(HistoryEntry {
                    attempt,
                    iteration,
                    best_cost,
                    entry: parse_json("swarm_history.entry", &entry)?,
                    created_at,
                })
            })
            .collect()
    }

    /// The raw bytes of a trace.
    pub async fn trace_raw(&self, trace_id: &str) -> Result<Vec<u8>> {
        let row: Option<(Vec<u8>,)> = sqlx::query_as("SELECT raw FROM traces WHERE id = ?1")
            .bind(trace_id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| r.0).ok_or_else(|| StoreError::NotFound {
            what: "trace",
            id: trace_id.to_string(),
        })
    }

    /// A trace's metadata (without its bytes).
    pub async fn trace(&self, trace_id: &str) -> Result<TraceMeta> {
        let row: Option<TraceRow> = sqlx::query_as(
            "SELECT id, subject_id, format, filename, sha256, size_bytes, created_at FROM traces WHERE id = ?1",
        )
        .bind(trace_id)
        .fetch_optional(&self.pool)
        .await?;
        row.ok_or_else(|| StoreError::NotFound {
            what: "trace",
            id: trace_id.to_string(),
        })?
        .into_meta()
    }

    // ------------------------------------------------------------ subjects

    /// Subjects, ordered by id, with the total count.
    pub async fn list_subjects(&self, limit: i64, offset: i64) -> Result<Page<Subject>> {
        let rows: Vec<SubjectRow> = sqlx::query_as(
            "SELECT id, label, metadata, created_at FROM subjects ORDER BY id LIMIT ?1 OFFSET ?2",
        )
        .bind(limit)
        .bind(offset)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM subjects")
            .fetch_one(&self.pool)
            .await?;
        Ok(Page {
            items: rows
                .into_iter()
                .map(SubjectRow::into_subject)
                .collect::<Result<_>>()?,
            total,
            limit,
            offset,
        })
    }

    /// A subject.
    pub async fn subject(&self, id: &str) -> Result<Subject> {
        let row: Option<SubjectRow> =
            sqlx::query_as("SELECT id, label, metadata, created_at FROM subjects WHERE id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
        row.ok_or_else(|| StoreError::NotFound {
            what: "subject",
            id: id.to_string(),
        })?
        .into_subject()
    }

    /// Creates a subject or updates its label and metadata.
    pub async fn upsert_subject(
        &self,
        id: &str,
        label: Option<&str>,
        metadata: &Value,
    ) -> Result<Subject> {
        sqlx::query(
            "INSERT INTO subjects (id, label, metadata, created_at) VALUES (?1, ?2, ?3, ?4) \
             ON CONFLICT(id) DO UPDATE SET label = excluded.label, metadata = excluded.metadata",
        )
        .bind(id)
        .bind(label)
        .bind(to_json_text(metadata))
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        self.subject(id).await
    }

    /// A subject's traces (metadata only), oldest first.
    pub async fn subject_traces(&self, subject_id: &str) -> Result<Vec<TraceMeta>> {
        let rows: Vec<TraceRow> = sqlx::query_as(
            "SELECT id, subject_id, format, filename, sha256, size_bytes, created_at FROM traces \
             WHERE subject_id = ?1 ORDER BY created_at, id",
        )
        .bind(subject_id)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter().map(TraceRow::into_meta).collect()
    }

    // ------------------------------------------------------ parameter sets

    /// Parameter sets matching the filter, newest first.
    pub async fn list_parameter_sets(
        &self,
        filter: &ParameterSetFilter,
    ) -> Result<Page<ParameterSet>> {
        let rows: Vec<PsetRow> = sqlx::query_as(pset_select!(
            "WHERE (?1 IS NULL OR controller = ?1) AND (?2 IS NULL OR subject_id = ?2) \
             AND (?3 IS NULL OR job_id = ?3) ORDER BY created_at DESC, id DESC LIMIT ?4 OFFSET ?5"
        ))
        .bind(&filter.controller)
        .bind(&filter.subject)
        .bind(&filter.job)
        .bind(filter.limit)
        .bind(filter.offset)
        .fetch_all(&self.pool)
        .await?;
        let (total,): (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM parameter_sets WHERE (?1 IS NULL OR controller = ?1) \
             AND (?2 IS NULL OR subject_id = ?2) AND (?3 IS NULL OR job_id = ?3)",
        )
        .bind(&filter.controller)
        .bind(&filter.subject)
        .bind(&filter.job)
        .fetch_one(&self.pool)
        .await?;
        Ok(Page {
            items: rows
                .into_iter()
                .map(PsetRow::into_set)
                .collect::<Result<_>>()?,
            total,
            limit: filter.limit,
            offset: filter.offset,
        })
    }

    /// A parameter set.
    pub async fn parameter_set(&self, id: &str) -> Result<ParameterSet> {
        let row: Option<PsetRow> = sqlx::query_as(pset_select!("WHERE id = ?1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.ok_or_else(|| StoreError::NotFound {
            what: "parameter set",
            id: id.to_string(),
        })?
        .into_set()
    }

    /// Imports a parameter set fitted elsewhere (source `import`), creating its
    /// subject when one is named and missing.
    pub async fn import_parameter_set(
        &self,
        subject_id: Option<&str>,
        set: &NewParameterSet,
    ) -> Result<ParameterSet> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        if let Some(subject) = subject_id {
            sqlx::query(
                "INSERT INTO subjects (id, created_at) VALUES (?1, ?2) ON CONFLICT(id) DO NOTHING",
            )
            .bind(subject)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        }
        let id = insert_parameter_set(&mut tx, set, subject_id, None, "import", now).await?;
        tx.commit().await?;
        self.parameter_set(&id).await
    }
}

async fn insert_trace(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    subject_id: &str,
    trace: &NewTrace,
    now: i64,
) -> Result<String> {
    let sha = sha256_hex(&trace.raw);
    let existing: Option<(String,)> =
        sqlx::query_as("SELECT id FROM traces WHERE subject_id = ?1 AND sha256 = ?2")
            .bind(subject_id)
            .bind(&sha)
            .fetch_optional(&mut **tx)
            .await?;
    if let Some((id,)) = existing {
        return Ok(id);
    }
    let id = new_id();
    sqlx::query(
        "INSERT INTO traces (id, subject_id, format, filename, sha256, size_bytes, raw, created_at) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
    )
    .bind(&id)
    .bind(subject_id)
    .bind(trace.format.as_str())
    .bind(&trace.filename)
    .bind(&sha)
    .bind(trace.raw.len() as i64)
    .bind(&trace.raw)
    .bind(now)
    .execute(&mut **tx)
    .await?;
    Ok(id)
}

async fn insert_parameter_set(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    set: &NewParameterSet,
    subject_id: Option<&str>,
    job_id: Option<&str>,
    source: &str,
    now: i64,
) -> Result<String> {
    let id = new_id();
    sqlx::query(
        "INSERT INTO parameter_sets (id, subject_id, job_id, source, controller, parameters, cost, ratings, \
         uncertainty, model_id, model_version, seed, collic_version, provenance, created_at) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
    )
    .bind(&id)
    .bind(subject_id)
    .bind(job_id)
    .bind(source)
    .bind(&set.controller)
    .bind(to_json_text(&set.parameters))
    .bind(set.cost)
    .bind(set.ratings.as_ref().map(to_json_text))
    .bind(set.uncertainty.as_ref().map(to_json_text))
    .bind(&set.model_id)
    .bind(&set.model_version)
    .bind(set.seed)
    .bind(&set.collic_version)
    .bind(to_json_text(&set.provenance))
    .bind(now)
    .execute(&mut **tx)
    .await?;
    Ok(id)
}

#[derive(FromRow)]
struct JobRow {
    id: String,
    subject_id: String,
    trace_id: String,
    controller: String,
    config: String,
    status: String,
    progress: Option<String>,
    error: Option<String>,
    idempotency_key: Option<String>,
    lease_owner: Option<String>,
    lease_expires_at: Option<i64>,
    attempts: i64,
    max_attempts: i64,
    cancel_requested: i64,
    created_at: i64,
    started_at: Option<i64>,
    finished_at: Option<i64>,
    updated_at: i64,
    parameter_set_id: Option<String>,
}

impl JobRow {
    fn into_job(self) -> Result<Job> {
        Ok(Job {
            status: JobStatus::parse(&self.status).ok_or_else(|| StoreError::Corrupt {
                column: "calibration_jobs.status",
                reason: self.status.clone(),
            })?,
            config: parse_json("calibration_jobs.config", &self.config)?,
            progress: parse_json_opt("calibration_jobs.progress", self.progress)?,
            error: parse_json_opt("calibration_jobs.error", self.error)?,
            id: self.id,
            subject_id: self.subject_id,
            trace_id: self.trace_id,
            controller: self.controller,
            idempotency_key: self.idempotency_key,
            lease_owner: self.lease_owner,
            lease_expires_at: self.lease_expires_at,
            attempts: self.attempts,
            max_attempts: self.max_attempts,
            cancel_requested: self.cancel_requested != 0,
            created_at: self.created_at,
            started_at: self.started_at,
            finished_at: self.finished_at,
            updated_at: self.updated_at,
            parameter_set_id: self.parameter_set_id,
        })
    }
}

#[derive(FromRow)]
struct TraceRow {
    id: String,
    subject_id: String,
    format: String,
    filename: Option<String>,
    sha256: String,
    size_bytes: i64,
    created_at: i64,
}

impl TraceRow {
    fn into_meta(self) -> Result<TraceMeta> {
        Ok(TraceMeta {
            format: TraceFormat::parse(&self.format).ok_or_else(|| StoreError::Corrupt {
                column: "traces.format",
                reason: self.format.clone(),
            })?,
            id: self.id,
            subject_id: self.subject_id,
            filename: self.filename,
            sha256: self.sha256,
            size_bytes: self.size_bytes,
            created_at: self.created_at,
        })
    }
}

#[derive(FromRow)]
struct SubjectRow {
    id: String,
    label: Option<String>,
    metadata: String,
    created_at: i64,
}

impl SubjectRow {
    fn into_subject(self) -> Result<Subject> {
        Ok(Subject {
            metadata: parse_json("subjects.metadata", &self.metadata)?,
            id: self.id,
            label: self.label,
            created_at: self.created_at,
        })
    }
}

#[derive(FromRow)]
struct PsetRow {
    id: String,
    subject_id: Option<String>,
    job_id: Option<String>,
    source: String,
    controller: String,
    parameters: String,
    cost: Option<f64>,
    ratings: Option<String>,
    uncertainty: Option<String>,
    model_id: String,
    model_version: String,
    seed: Option<i64>,
    collic_version: String,
    provenance: String,
    created_at: i64,
}

impl PsetRow {
    fn into_set(self) -> Result<ParameterSet> {
        Ok(ParameterSet {
            parameters: parse_json("parameter_sets.parameters", &self.parameters)?,
            ratings: parse_json_opt("parameter_sets.ratings", self.ratings)?,
            uncertainty: parse_json_opt("parameter_sets.uncertainty", self.uncertainty)?,
            provenance: parse_json("parameter_sets.provenance", &self.provenance)?,
            id: self.id,
            subject_id: self.subject_id,
            job_id: self.job_id,
            source: self.source,
            controller: self.controller,
            cost: self.cost,
            model_id: self.model_id,
            model_version: self.model_version,
            seed: self.seed,
            collic_version: self.collic_version,
            created_at: self.created_at,
        })
    }
}
