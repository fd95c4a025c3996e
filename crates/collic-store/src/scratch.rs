//! Throw-away PostgreSQL databases for tests and benchmarks: one fresh
//! database per run (`collic_test_<random>`), dropped at the end.
//!
//! The server is named by `COLLIC_TEST_POSTGRES_URL` (default
//! `postgres://postgres@127.0.0.1:5432/postgres`, a database the role may
//! connect to and create databases from). `COLLIC_SKIP_POSTGRES=1` tells
//! callers to skip PostgreSQL runs; otherwise an unreachable server is an error.

use sqlx::postgres::PgConnectOptions;
use sqlx::{ConnectOptions, Connection};
use std::str::FromStr;

use crate::Result;

/// Default admin URL of [`ScratchDatabase::create`].
pub const DEFAULT_ADMIN_URL: &str = "postgres://postgres@127.0.0.1:5432/postgres";

/// The admin URL: `COLLIC_TEST_POSTGRES_URL` or [`DEFAULT_ADMIN_URL`].
pub fn admin_url() -> String {
    std::env::var("COLLIC_TEST_POSTGRES_URL")
        .ok()
        .filter(|u| !u.trim().is_empty())
        .unwrap_or_else(|| DEFAULT_ADMIN_URL.to_string())
}

/// Whether `COLLIC_SKIP_POSTGRES=1` asks to skip PostgreSQL runs.
pub fn skip_postgres() -> bool {
    std::env::var("COLLIC_SKIP_POSTGRES").is_ok_and(|v| v.trim() == "1")
}

/// A freshly created, empty PostgreSQL database.
#[derive(Debug, Clone)]
pub struct ScratchDatabase {
    /// URL of the new database (pass it to [`crate::Store::connect`]).
    pub url: String,
    /// Its name.
    pub name: String,
    admin: String,
}

impl ScratchDatabase {
    /// Creates `collic_test_<random>` on the server of [`admin_url`].
    pub async fn create() -> Result<Self> {
        Self::create_on(&admin_url()).await
    }

    /// Creates `collic_test_<random>` on the server of `admin` (a URL of a
    /// database the role may connect to, with CREATEDB).
    pub async fn create_on(admin: &str) -> Result<Self> {
        let name = format!("collic_test_{}", uuid::Uuid::new_v4().simple());
        let options = PgConnectOptions::from_str(admin)?;
        let mut conn = options.connect().await?;
        // `name` is generated here: [a-z0-9_] only, safe to splice.
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&mut conn)
            .await?;
        conn.close().await?;
        let url = options.clone().database(&name).to_url_lossy().to_string();
        Ok(Self {
            url,
            name,
            admin: admin.to_string(),
        })
    }

    /// Drops the database, closing other sessions on it (`WITH (FORCE)`).
    pub async fn drop_database(&self) -> Result<()> {
        let mut conn = PgConnectOptions::from_str(&self.admin)?.connect().await?;
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "DROP DATABASE IF EXISTS {} WITH (FORCE)",
            self.name
        )))
        .execute(&mut conn)
        .await?;
        conn.close().await?;
        Ok(())
    }

    /// [`Self::drop_database`] from synchronous code (its own small runtime).
    pub fn drop_blocking(&self) -> Result<()> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(sqlx::Error::Io)?;
        runtime.block_on(self.drop_database())
    }

    /// [`Self::create`] from synchronous code (its own small runtime).
    pub fn create_blocking() -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(sqlx::Error::Io)?;
        runtime.block_on(Self::create())
    }
}
