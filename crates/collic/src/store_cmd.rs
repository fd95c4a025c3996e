//! The one way a command reaches the store: a current-thread tokio runtime
//! around the store calls (commands are synchronous; the store is async).

use std::future::Future;

use anyhow::{Context, Result};
use collic_store::{Store, StoreError};

/// Runs `work` to completion on a fresh current-thread tokio runtime.
pub fn block_on<F: Future>(work: F) -> Result<F::Output> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("tokio runtime")?;
    Ok(rt.block_on(work))
}

/// Opens the database `db` names (URL or SQLite path, created and migrated
/// when new), runs `work` on it and closes it. An error of the store names
/// the flag and the task: `--db {db}: {what}`.
pub fn with_store<T>(
    db: &str,
    what: &str,
    work: impl AsyncFnOnce(&Store) -> Result<T, StoreError>,
) -> Result<T> {
    block_on(async {
        let store = Store::connect(db).await?;
        let out = work(&store).await;
        store.close().await;
        out
    })?
    .with_context(|| format!("--db {db}: {what}"))
}
