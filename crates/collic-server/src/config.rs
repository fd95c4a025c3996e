//! Service configuration: flags, `COLLIC_*` environment variables and an
//! optional JSON or YAML file, in that order of precedence, then defaults.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use serde::Deserialize;

use crate::validate::Limits;

/// Arguments of `collic serve` (embed with `#[command(flatten)]` or as a
/// subcommand's args). Every option is also read from its `COLLIC_*` variable
/// and from the `--config` file; unset options take the defaults listed.
#[derive(Debug, Clone, Default, clap::Args, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeArgs {
    /// Database: an SQLite file (created when missing), an `sqlite:` URL or a
    /// `postgres://user@host/db` URL; migrated on start [default: collic.db].
    #[arg(long, env = "COLLIC_DB")]
    pub db: Option<PathBuf>,
    /// Most pooled database connections of this process [default: 8].
    #[arg(long, env = "COLLIC_DB_MAX_CONNECTIONS")]
    pub db_max_connections: Option<u32>,
    /// Address to listen on; port 0 picks a free port [default: 127.0.0.1:8080].
    #[arg(long, env = "COLLIC_BIND")]
    pub bind: Option<String>,
    /// Calibration worker threads; 0 serves the API only (separate `collic
    /// worker` processes run the jobs) [default: 1].
    #[arg(long, env = "COLLIC_WORKERS")]
    pub workers: Option<usize>,
    /// Bearer token required on every mutating route when set.
    #[arg(long, env = "COLLIC_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Allowed CORS origins, comma-separated, or `*` [default: none].
    #[arg(long, env = "COLLIC_CORS_ORIGINS")]
    pub cors_origins: Option<String>,
    /// Request body limit in MiB [default: 32].
    #[arg(long, env = "COLLIC_BODY_LIMIT_MB")]
    pub body_limit_mb: Option<usize>,
    /// Largest optimiser swarm accepted [default: 200].
    #[arg(long, env = "COLLIC_MAX_SWARM")]
    pub max_swarm: Option<u64>,
    /// Most optimiser generations accepted [default: 1000].
    #[arg(long, env = "COLLIC_MAX_GENERATIONS")]
    pub max_generations: Option<u64>,
    /// Most samples in an uploaded trace [default: 200000].
    #[arg(long, env = "COLLIC_MAX_TRACE_SAMPLES")]
    pub max_trace_samples: Option<usize>,
    /// Job lease in seconds; a job whose worker stops heartbeating is re-queued
    /// after it [default: 30].
    #[arg(long, env = "COLLIC_LEASE_SECS")]
    pub lease_secs: Option<f64>,
    /// Attempts of a job whose worker keeps dying before it fails [default: 3].
    #[arg(long, env = "COLLIC_MAX_ATTEMPTS")]
    pub max_attempts: Option<u32>,
    /// Optional JSON or YAML file with these same keys (snake_case).
    #[arg(long = "config", env = "COLLIC_CONFIG")]
    #[serde(skip)]
    pub config_file: Option<PathBuf>,
}

/// Arguments of `collic worker`: a process that only runs calibration jobs
/// from a shared database (no HTTP). Also read from the same `COLLIC_*`
/// variables and `--config` file as [`ServeArgs`].
#[derive(Debug, Clone, Default, clap::Args)]
pub struct WorkerArgs {
    /// Database URL (`postgres://user@host/db`) or SQLite file shared with the
    /// API process [default: collic.db].
    #[arg(long, env = "COLLIC_DB")]
    pub db: Option<PathBuf>,
    /// Worker threads of this process, each running one job at a time [default: 1].
    #[arg(long, env = "COLLIC_WORKERS")]
    pub workers: Option<usize>,
    /// Job lease in seconds (must match the API's, which reaps expired leases
    /// too) [default: 30].
    #[arg(long, env = "COLLIC_LEASE_SECS")]
    pub lease_secs: Option<f64>,
    /// Most pooled database connections of this process [default: 8].
    #[arg(long, env = "COLLIC_DB_MAX_CONNECTIONS")]
    pub db_max_connections: Option<u32>,
    /// Optional JSON or YAML file with the `collic serve` keys (snake_case).
    #[arg(long = "config", env = "COLLIC_CONFIG")]
    pub config_file: Option<PathBuf>,
}

impl WorkerArgs {
    /// Merges flags/env with the optional file and the defaults; at least one
    /// worker thread.
    pub fn resolve(&self) -> anyhow::Result<ServerConfig> {
        let config = ServeArgs {
            db: self.db.clone(),
            workers: self.workers,
            lease_secs: self.lease_secs,
            db_max_connections: self.db_max_connections,
            config_file: self.config_file.clone(),
            ..Default::default()
        }
        .resolve()?;
        anyhow::ensure!(
            config.workers >= 1,
            "--workers must be 1..=256 for a worker process, got 0"
        );
        Ok(config)
    }
}

/// The resolved configuration of a server.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Database file or URL (`sqlite:...`, `postgres://...`).
    pub db: PathBuf,
    /// Connection-pool size of this process.
    pub db_max_connections: u32,
    /// Listen address.
    pub bind: SocketAddr,
    /// Worker threads.
    pub workers: usize,
    /// Bearer token for mutating routes.
    pub token: Option<String>,
    /// CORS origins (`*` alone for any).
    pub cors_origins: Vec<String>,
    /// Body and size caps.
    pub limits: Limits,
    /// Job lease.
    pub lease: Duration,
    /// Attempt cap of jobs.
    pub max_attempts: u32,
}

impl ServerConfig {
    /// Defaults with this database file.
    pub fn with_db(db: impl Into<PathBuf>) -> Self {
        Self {
            db: db.into(),
            db_max_connections: 8,
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            workers: 1,
            token: None,
            cors_origins: Vec::new(),
            limits: Limits::default(),
            lease: Duration::from_secs(30),
            max_attempts: 3,
        }
    }
}

fn read_file(path: &Path) -> anyhow::Result<ServeArgs> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading config file {}", path.display()))?;
    let is_json = path.extension().is_some_and(|e| e == "json");
    let args: ServeArgs = if is_json {
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
    } else {
        serde_yaml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
    };
    Ok(args)
}

impl ServeArgs {
    /// Merges flags/env with the optional file and the defaults, and checks values.
    pub fn resolve(&self) -> anyhow::Result<ServerConfig> {
        let file = match &self.config_file {
            Some(path) => read_file(path)?,
            None => ServeArgs::default(),
        };
        let d = ServerConfig::with_db("collic.db");
        let bind_text = self
            .bind
            .clone()
            .or(file.bind)
            .unwrap_or_else(|| d.bind.to_string());
        let bind: SocketAddr = bind_text.parse().with_context(|| {
            format!("--bind {bind_text:?}: expected HOST:PORT such as 127.0.0.1:8080")
        })?;
        let workers = self.workers.or(file.workers).unwrap_or(d.workers);
        anyhow::ensure!(
            (0..=256).contains(&workers),
            "--workers must be 0..=256, got {workers}"
        );
        let db_max_connections = self
            .db_max_connections
            .or(file.db_max_connections)
            .unwrap_or(d.db_max_connections);
        anyhow::ensure!(
            (1..=1000).contains(&db_max_connections),
            "--db-max-connections must be 1..=1000, got {db_max_connections}"
        );
        let body_mb = self.body_limit_mb.or(file.body_limit_mb).unwrap_or(32);
        anyhow::ensure!(
            (1..=4096).contains(&body_mb),
            "--body-limit-mb must be 1..=4096"
        );
        let lease_secs = self.lease_secs.or(file.lease_secs).unwrap_or(30.0);
        anyhow::ensure!(
            lease_secs.is_finite() && (0.2..=3600.0).contains(&lease_secs),
            "--lease-secs must be between 0.2 and 3600"
        );
        let max_attempts = self.max_attempts.or(file.max_attempts).unwrap_or(3);
        anyhow::ensure!(
            (1..=100).contains(&max_attempts),
            "--max-attempts must be 1..=100"
        );
        let cors = self
            .cors_origins
            .clone()
            .or(file.cors_origins)
            .unwrap_or_default();
        let token = self.token.clone().or(file.token).filter(|t| !t.is_empty());
        let defaults = Limits::default();
        Ok(ServerConfig {
            db: self.db.clone().or(file.db).unwrap_or(d.db),
            db_max_connections,
            bind,
            workers,
            token,
            cors_origins: cors
                .split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(String::from)
                .collect(),
            limits: Limits {
                body_limit: body_mb * 1024 * 1024,
                max_swarm: self
                    .max_swarm
                    .or(file.max_swarm)
                    .unwrap_or(defaults.max_swarm),
                max_generations: self
                    .max_generations
                    .or(file.max_generations)
                    .unwrap_or(defaults.max_generations),
                max_trace_samples: self
                    .max_trace_samples
                    .or(file.max_trace_samples)
                    .unwrap_or(defaults.max_trace_samples),
                max_fleet_size: defaults.max_fleet_size,
            },
            lease: Duration::from_secs_f64(lease_secs),
            max_attempts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file_which_overrides_defaults() {
        let dir = std::env::temp_dir().join(format!("collic-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("serve.yaml");
        std::fs::write(
            &file,
            "workers: 3\nbind: 0.0.0.0:9000\nmax_swarm: 50\ncors_origins: 'http://a, http://b'\n",
        )
        .expect("write");
        let args = ServeArgs {
            bind: Some("127.0.0.1:0".into()),
            config_file: Some(file.clone()),
            ..Default::default()
        };
        let c = args.resolve().expect("resolve");
        assert_eq!(c.bind.to_string(), "127.0.0.1:0");
        assert_eq!(c.workers, 3);
        assert_eq!(c.limits.max_swarm, 50);
        assert_eq!(c.limits.body_limit, 32 * 1024 * 1024);
        assert_eq!(
            c.cors_origins,
            vec!["http://a".to_string(), "http://b".to_string()]
        );
        assert_eq!(c.db, PathBuf::from("collic.db"));
        std::fs::write(&file, "wokers: 3\n").expect("write");
        assert!(
            args.resolve().is_err(),
            "unknown keys in the file are errors"
        );
        let api_only = ServeArgs {
            workers: Some(0),
            db: Some("postgres://u@h/db".into()),
            ..Default::default()
        };
        assert_eq!(api_only.resolve().expect("workers 0").workers, 0);
        let bad = ServeArgs {
            workers: Some(257),
            ..Default::default()
        };
        assert!(bad.resolve().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
