//! Campaigns (many traces x controllers submitted at once, one job each)
//! and optimiser checkpoints of jobs (migration 0005).
//!
//! [`Store::create_campaign`] writes the campaign, its subjects, traces and
//! every job (queued, or already failed for a file that could not be read)
//! in one transaction, so a campaign is either wholly there or not at all.
//! [`Store::save_checkpoint`] follows the queue's discipline: only the
//! current lease holder of a running job (owner and attempt) may write.

use serde_json::Value;
use sqlx::FromRow;

use crate::*;

/// One job of a new campaign.
#[derive(Debug, Clone)]
pub struct NewCampaignJob {
    /// The file (archive member or multipart file name) the trace came from.
    pub file: String,
    /// Subject of the trace.
    pub subject_id: String,
    /// The trace.
    pub trace: NewTrace,
    /// Controller fitted.
    pub controller: String,
    /// The job's calibration config (as `POST /calibrations` accepts it).
    pub config: Value,
    /// `Some(error)` (JSON `{code, message}`): the job is stored as failed
    /// at once (a file that could not be read); `None`: queued.
    pub failed: Option<Value>,
}

/// A new campaign.
#[derive(Debug, Clone)]
pub struct NewCampaign {
    /// Optional name.
    pub name: Option<String>,
    /// Controllers, in order.
    pub controllers: Vec<String>,
    /// The manifest's job template (JSON).
    pub config: Value,
    /// Every file with its subject, format and problems (JSON array).
    pub files: Value,
    /// Cluster settings (JSON); `None`: no cluster run at the end.
    pub cluster: Option<Value>,
    /// Jobs, in order.
    pub jobs: Vec<NewCampaignJob>,
    /// Attempts of each job.
    pub max_attempts: u32,
}

/// A stored campaign.
#[derive(Debug, Clone, PartialEq)]
pub struct Campaign {
    /// Id (UUID).
    pub id: String,
    /// Optional name.
    pub name: Option<String>,
    /// Controllers.
    pub controllers: Value,
    /// Job template.
    pub config: Value,
    /// Every file with its subject, format and problems.
    pub files: Value,
    /// Cluster settings (`None`: no cluster run).
    pub cluster: Option<Value>,
    /// `none` (no cluster run asked), `pending`, `running`, `done`.
    pub cluster_state: String,
    /// Per controller: cluster run id or the reason there is none.
    pub cluster_result: Option<Value>,
    /// Unix ms.
    pub created_at: i64,
    /// Unix ms.
    pub updated_at: i64,
}

/// One job of a campaign, with where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignJob {
    /// Position in the campaign (0-based).
    pub position: i64,
    /// Source file.
    pub file: String,
    /// Subject.
    pub subject_id: String,
    /// Controller.
    pub controller: String,
    /// The job itself.
    pub job: Job,
}

/// The latest checkpoint of a job.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Job.
    pub job_id: String,
    /// Attempt that wrote it.
    pub attempt: i64,
    /// Stage (`swarm`, `swarm_done`, ...).
    pub stage: String,
    /// Evaluations done when it was written.
    pub evaluations: i64,
    /// The serialised optimiser state (opaque to the store).
    pub data: Vec<u8>,
    /// Unix ms.
    pub updated_at: i64,
}

#[derive(FromRow)]
struct CampaignRow {
    id: String,
    name: Option<String>,
    controllers: String,
    config: String,
    files: String,
    cluster: Option<String>,
    cluster_state: String,
    cluster_result: Option<String>,
    created_at: i64,
    updated_at: i64,
}

impl CampaignRow {
    fn into_campaign(self) -> Result<Campaign> {
        Ok(Campaign {
            controllers: parse_json("campaigns.controllers", &self.controllers)?,
            config: parse_json("campaigns.config", &self.config)?,
            files: parse_json("campaigns.files", &self.files)?,
            cluster: parse_json_opt("campaigns.cluster", self.cluster)?,
            cluster_result: parse_json_opt("campaigns.cluster_result", self.cluster_result)?,
            id: self.id,
            name: self.name,
            cluster_state: self.cluster_state,
            created_at: self.created_at,
            updated_at: self.updated_at,
        })
    }
}

macro_rules! campaign_select {
    ($tail:literal) => {
        concat!(
            "SELECT id, name, controllers, config, files, cluster, cluster_state, \
             cluster_result, created_at, updated_at FROM campaigns ",
            $tail
        )
    };
}

/// How long a cluster computation may hold its claim before another
/// process may take it over (the claimer died).
const CLUSTER_CLAIM_MS: i64 = 120_000;

impl Store {
    /// Stores a campaign with every subject, trace and job in one
    /// transaction; returns it.
    pub async fn create_campaign(&self, c: &NewCampaign) -> Result<Campaign> {
        let id = new_id();
        let id_ref = &id;
        db!(self, |p| {
            let now = now_ms();
            let mut tx = p.begin().await?;
            sqlx::query(
                "INSERT INTO campaigns (id, name, controllers, config, files, cluster, cluster_state, \
                 created_at, updated_at) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $8)",
            )
            .bind(id_ref)
            .bind(&c.name)
            .bind(to_json_text(&Value::from(c.controllers.clone())))
            .bind(to_json_text(&c.config))
            .bind(to_json_text(&c.files))
            .bind(c.cluster.as_ref().map(to_json_text))
            .bind(if c.cluster.is_some() { "pending" } else { "none" })
            .bind(now)
            .execute(&mut *tx)
            .await?;
            for (position, j) in c.jobs.iter().enumerate() {
                sqlx::query(
                    "INSERT INTO subjects (id, created_at) VALUES ($1, $2) ON CONFLICT(id) DO NOTHING",
                )
                .bind(&j.subject_id)
                .bind(now)
                .execute(&mut *tx)
                .await?;
                let trace_id = insert_trace!(tx, &j.subject_id, &j.trace, now);
                let job_id = new_id();
                let (status, error, finished) = match &j.failed {
                    Some(e) => ("failed", Some(to_json_text(e)), Some(now)),
                    None => ("queued", None, None),
                };
                sqlx::query(
                    "INSERT INTO calibration_jobs (id, subject_id, trace_id, controller, config, status, \
                     error, max_attempts, created_at, finished_at, updated_at) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $9)",
                )
                .bind(&job_id)
                .bind(&j.subject_id)
                .bind(&trace_id)
                .bind(&j.controller)
                .bind(to_json_text(&j.config))
                .bind(status)
                .bind(error)
                .bind(i64::from(c.max_attempts.max(1)))
                .bind(now)
                .bind(finished)
                .execute(&mut *tx)
                .await?;
                sqlx::query(
                    "INSERT INTO campaign_jobs (campaign_id, job_id, position, file, subject_id, controller) \
                     VALUES ($1, $2, $3, $4, $5, $6)",
                )
                .bind(id_ref)
                .bind(&job_id)
                .bind(position as i64)
                .bind(&j.file)
                .bind(&j.subject_id)
                .bind(&j.controller)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
            Ok(())
        })?;
        self.campaign(&id).await
    }

    /// The campaign with this id.
    pub async fn campaign(&self, id: &str) -> Result<Campaign> {
        let row: Option<CampaignRow> = db!(self, |p| {
            Ok(sqlx::query_as(campaign_select!("WHERE id = $1"))
                .bind(id)
                .fetch_optional(p)
                .await?)
        })?;
        row.ok_or_else(|| StoreError::NotFound {
            what: "campaign",
            id: id.to_string(),
        })?
        .into_campaign()
    }

    /// Campaigns, newest first, with the total count.
    pub async fn list_campaigns(&self, limit: i64, offset: i64) -> Result<Page<Campaign>> {
        let (rows, total): (Vec<CampaignRow>, i64) = db!(self, |p| {
            let rows = sqlx::query_as(campaign_select!(
                "ORDER BY created_at DESC, id DESC LIMIT $1 OFFSET $2"
            ))
            .bind(limit)
            .bind(offset)
            .fetch_all(p)
            .await?;
            let (total,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM campaigns")
                .fetch_one(p)
                .await?;
            Ok((rows, total))
        })?;
        Page::from_rows(rows, CampaignRow::into_campaign, total, limit, offset)
    }

    /// Job counts by status (`queued`, `running`, ...; only statuses that
    /// occur) of each campaign of `campaign_ids` (one grouped query each).
    pub async fn campaign_status_counts(
        &self,
        campaign_ids: &[String],
    ) -> Result<std::collections::HashMap<String, std::collections::BTreeMap<String, i64>>> {
        let mut out = std::collections::HashMap::new();
        for id in campaign_ids {
            let rows: Vec<(String, i64)> = db!(self, |p| {
                Ok(sqlx::query_as(
                    "SELECT j.status, COUNT(*) FROM campaign_jobs c \
                     JOIN calibration_jobs j ON j.id = c.job_id \
                     WHERE c.campaign_id = $1 GROUP BY j.status",
                )
                .bind(id)
                .fetch_all(p)
                .await?)
            })?;
            out.insert(id.clone(), rows.into_iter().collect());
        }
        Ok(out)
    }

    /// Every job of a campaign in order, with its source file.
    pub async fn campaign_jobs(&self, campaign_id: &str) -> Result<Vec<CampaignJob>> {
        self.campaign(campaign_id).await?;
        let rows: Vec<(i64, String, String, String, String)> = db!(self, |p| {
            Ok(sqlx::query_as(
                "SELECT position, file, subject_id, controller, job_id FROM campaign_jobs \
                 WHERE campaign_id = $1 ORDER BY position",
            )
            .bind(campaign_id)
            .fetch_all(p)
            .await?)
        })?;
        let jobs: Vec<rows::JobRow> = db!(self, |p| {
            Ok(sqlx::query_as(job_select!(
                "JOIN campaign_jobs c ON c.job_id = j.id WHERE c.campaign_id = $1 ORDER BY c.position"
            ))
            .bind(campaign_id)
            .fetch_all(p)
            .await?)
        })?;
        let mut by_id = std::collections::HashMap::new();
        for r in jobs {
            let job = r.into_job()?;
            by_id.insert(job.id.clone(), job);
        }
        rows.into_iter()
            .map(|(position, file, subject_id, controller, job_id)| {
                let job = by_id.remove(&job_id).ok_or_else(|| StoreError::Corrupt {
                    column: "campaign_jobs.job_id",
                    reason: format!("job {job_id} missing"),
                })?;
                Ok(CampaignJob {
                    position,
                    file,
                    subject_id,
                    controller,
                    job,
                })
            })
            .collect()
    }

    /// The campaign a job belongs to, if any.
    pub async fn campaign_of_job(&self, job_id: &str) -> Result<Option<String>> {
        let row: Option<(String,)> = db!(self, |p| {
            Ok(
                sqlx::query_as("SELECT campaign_id FROM campaign_jobs WHERE job_id = $1")
                    .bind(job_id)
                    .fetch_optional(p)
                    .await?,
            )
        })?;
        Ok(row.map(|r| r.0))
    }

    /// Claims the end-of-campaign cluster computation: `true` for exactly
    /// one caller while the campaign's cluster run is pending (or a
    /// previous claim is older than two minutes: its process died).
    pub async fn claim_campaign_clusters(&self, campaign_id: &str) -> Result<bool> {
        let n = db!(self, |p| {
            let now = now_ms();
            Ok(sqlx::query(
                "UPDATE campaigns SET cluster_state = 'running', cluster_claimed_at = $1, updated_at = $1 \
                 WHERE id = $2 AND (cluster_state = 'pending' \
                   OR (cluster_state = 'running' AND cluster_claimed_at < $3))",
            )
            .bind(now)
            .bind(campaign_id)
            .bind(now - CLUSTER_CLAIM_MS)
            .execute(p)
            .await?
            .rows_affected())
        })?;
        Ok(n == 1)
    }

    /// Attaches the cluster result (per controller: run id or reason) to a
    /// campaign whose clusters this caller claimed.
    pub async fn finish_campaign_clusters(&self, campaign_id: &str, result: &Value) -> Result<()> {
        db!(self, |p| {
            let now = now_ms();
            sqlx::query(
                "UPDATE campaigns SET cluster_state = 'done', cluster_result = $1, updated_at = $2 \
                 WHERE id = $3 AND cluster_state = 'running'",
            )
            .bind(to_json_text(result))
            .bind(now)
            .bind(campaign_id)
            .execute(p)
            .await?;
            Ok(())
        })
    }

    /// The parameter sets of a campaign's succeeded jobs of one controller.
    pub async fn campaign_parameter_sets(
        &self,
        campaign_id: &str,
        controller: &str,
    ) -> Result<Vec<ParameterSet>> {
        let rows: Vec<rows::PsetRow> = db!(self, |p| {
            Ok(sqlx::query_as(pset_select!(
                "WHERE job_id IN (SELECT job_id FROM campaign_jobs WHERE campaign_id = $1 AND controller = $2) \
                 ORDER BY id"
            ))
            .bind(campaign_id)
            .bind(controller)
            .fetch_all(p)
            .await?)
        })?;
        rows.into_iter().map(rows::PsetRow::into_set).collect()
    }

    // ----------------------------------------------------------- checkpoints

    /// Stores the job's latest optimiser checkpoint, guarded like progress:
    /// only `lease.owner` holding the running job in `lease.attempt` may
    /// write ([`StoreError::LeaseLost`] otherwise). Replaces the previous one.
    pub async fn save_checkpoint(
        &self,
        lease: &LeaseRef<'_>,
        stage: &str,
        evaluations: i64,
        data: &[u8],
    ) -> Result<()> {
        db!(self, |p| {
            let now = now_ms();
            let mut tx = p.begin().await?;
            // Takes the job's row lock, so a concurrent finish by a new lease
            // holder orders with this write.
            let held = sqlx::query(
                "UPDATE calibration_jobs SET updated_at = updated_at \
                 WHERE id = $1 AND status = 'running' AND lease_owner = $2 AND attempts = $3",
            )
            .bind(lease.job_id)
            .bind(lease.owner)
            .bind(lease.attempt)
            .execute(&mut *tx)
            .await?;
            if held.rows_affected() != 1 {
                return Err(StoreError::LeaseLost {
                    job_id: lease.job_id.to_string(),
                });
            }
            sqlx::query(
                "INSERT INTO job_checkpoints (job_id, attempt, stage, evaluations, data, updated_at) \
                 VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT(job_id) DO UPDATE SET attempt = excluded.attempt, \
                 stage = excluded.stage, evaluations = excluded.evaluations, data = excluded.data, \
                 updated_at = excluded.updated_at",
            )
            .bind(lease.job_id)
            .bind(lease.attempt)
            .bind(stage)
            .bind(evaluations)
            .bind(data)
            .bind(now)
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(())
        })
    }

    /// The job's latest checkpoint, if any.
    pub async fn checkpoint(&self, job_id: &str) -> Result<Option<Checkpoint>> {
        let row: Option<(String, i64, String, i64, Vec<u8>, i64)> = db!(self, |p| {
            Ok(sqlx::query_as(
                "SELECT job_id, attempt, stage, evaluations, data, updated_at FROM job_checkpoints \
                 WHERE job_id = $1",
            )
            .bind(job_id)
            .fetch_optional(p)
            .await?)
        })?;
        Ok(row.map(
            |(job_id, attempt, stage, evaluations, data, updated_at)| Checkpoint {
                job_id,
                attempt,
                stage,
                evaluations,
                data,
                updated_at,
            },
        ))
    }
}
