-- collic-store schema, version 1 (PostgreSQL). The same tables, columns and
-- constraints as ../0001_initial.sql (SQLite); only the types differ: integers
-- are BIGINT (Rust i64), reals DOUBLE PRECISION, raw bytes BYTEA. JSON stays
-- TEXT so both backends store and return identical documents.
-- Timestamps are integer Unix milliseconds (UTC).

CREATE TABLE subjects (
    id          TEXT PRIMARY KEY NOT NULL,
    label       TEXT,
    metadata    TEXT NOT NULL DEFAULT '{}',   -- JSON object
    created_at  BIGINT NOT NULL
);

-- Raw uploads are kept byte for byte with their SHA-256.
CREATE TABLE traces (
    id            TEXT PRIMARY KEY NOT NULL,
    subject_id    TEXT NOT NULL REFERENCES subjects(id),
    format        TEXT NOT NULL CHECK (format IN ('csv', 'c3d', 'json')),
    filename      TEXT,
    sha256        TEXT NOT NULL,
    size_bytes    BIGINT NOT NULL,
    raw           BYTEA NOT NULL,
    created_at    BIGINT NOT NULL
);
CREATE UNIQUE INDEX traces_subject_sha256 ON traces(subject_id, sha256);

CREATE TABLE calibration_jobs (
    id               TEXT PRIMARY KEY NOT NULL,
    subject_id       TEXT NOT NULL REFERENCES subjects(id),
    trace_id         TEXT NOT NULL REFERENCES traces(id),
    controller       TEXT NOT NULL,
    config           TEXT NOT NULL,            -- JSON object, as accepted
    status           TEXT NOT NULL DEFAULT 'queued'
                     CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    progress         TEXT,                     -- JSON, latest progress event
    error            TEXT,                     -- JSON {code, message}, when failed
    idempotency_key  TEXT UNIQUE,
    request_sha256   TEXT,                     -- of the request that carried the key
    lease_owner      TEXT,
    lease_expires_at BIGINT,
    attempts         BIGINT NOT NULL DEFAULT 0,
    max_attempts     BIGINT NOT NULL DEFAULT 3 CHECK (max_attempts >= 1),
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    created_at       BIGINT NOT NULL,
    started_at       BIGINT,
    finished_at      BIGINT,
    updated_at       BIGINT NOT NULL
);
CREATE INDEX calibration_jobs_status ON calibration_jobs(status, created_at);
CREATE INDEX calibration_jobs_subject ON calibration_jobs(subject_id, created_at);

-- job_id is UNIQUE: a calibration job stores at most one parameter set.
CREATE TABLE parameter_sets (
    id              TEXT PRIMARY KEY NOT NULL,
    subject_id      TEXT REFERENCES subjects(id),
    job_id          TEXT UNIQUE REFERENCES calibration_jobs(id),
    source          TEXT NOT NULL CHECK (source IN ('calibration', 'import')),
    controller      TEXT NOT NULL,
    parameters      TEXT NOT NULL,             -- JSON object name -> value
    cost            DOUBLE PRECISION,
    ratings         TEXT,                      -- JSON
    uncertainty     TEXT,                      -- JSON
    model_id        TEXT NOT NULL,
    model_version   TEXT NOT NULL,
    seed            BIGINT,
    collic_version  TEXT NOT NULL,
    provenance      TEXT NOT NULL DEFAULT '{}', -- JSON object
    created_at      BIGINT NOT NULL
);
CREATE INDEX parameter_sets_controller ON parameter_sets(controller, created_at);
CREATE INDEX parameter_sets_subject ON parameter_sets(subject_id, created_at);

-- One row per optimiser iteration and attempt (a re-queued job starts a new attempt).
CREATE TABLE swarm_history (
    job_id      TEXT NOT NULL REFERENCES calibration_jobs(id),
    attempt     BIGINT NOT NULL,
    iteration   BIGINT NOT NULL,
    best_cost   DOUBLE PRECISION,
    entry       TEXT NOT NULL,                 -- JSON progress event
    created_at  BIGINT NOT NULL,
    PRIMARY KEY (job_id, attempt, iteration)
);

-- Clustering runs over stored parameter sets (filled by a later issue).
CREATE TABLE cluster_runs (
    id          TEXT PRIMARY KEY NOT NULL,
    config      TEXT NOT NULL,
    status      TEXT NOT NULL,
    result      TEXT,
    created_at  BIGINT NOT NULL,
    finished_at BIGINT
);
