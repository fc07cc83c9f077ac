-- no-transaction
-- Version 9: model search. A sweep's `[prune]` rule (JSON of dha_proto::search::Prune, NULL for
-- grids); each trial's bracket and trial number; the rung its next lease stops at; a trial's
-- value at each rung it reached and the decision taken there, with what it compared. Two job
-- states join the five: `paused` (stopped at a rung, its checkpoint kept, waiting for its
-- decision: leased to no worker) and `pruned` (stopped early by the rule: its result is the
-- best model up to its rung; never retried).
--
-- SQLite cannot change a CHECK constraint in place: `jobs` is rebuilt, in one transaction, with
-- foreign keys off while the old table is dropped and the new one renamed into its place (the
-- other tables' references name `jobs` and find the new one).
PRAGMA foreign_keys = OFF;
BEGIN;
CREATE TABLE jobs_v9 (
    id            INTEGER PRIMARY KEY,
    sweep_id      INTEGER NOT NULL REFERENCES sweeps (id),
    config_hash   TEXT    NOT NULL,
    seed          INTEGER NOT NULL,
    status        TEXT    NOT NULL DEFAULT 'queued'
                  CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled', 'paused', 'pruned')),
    -- Attempts started in all (the highest attempt number).
    attempts      INTEGER NOT NULL DEFAULT 0,
    -- Attempts lost to dead or hung workers since the last retry; at max_attempts the job fails.
    lost_attempts INTEGER NOT NULL DEFAULT 0,
    error         TEXT,
    spec          TEXT    NOT NULL CHECK (json_valid(spec)),
    system        TEXT    GENERATED ALWAYS AS (spec ->> '$.system.kind') STORED,
    group_name    TEXT    GENERATED ALWAYS AS (spec ->> '$.system.group') STORED,
    state_dim     INTEGER GENERATED ALWAYS AS (spec ->> '$.system.state_dim') STORED,
    noise_level   INTEGER GENERATED ALWAYS AS (spec ->> '$.system.noise_level') STORED,
    n_constraints INTEGER GENERATED ALWAYS AS (spec ->> '$.system.n_constraints') STORED,
    train_ratio   REAL    GENERATED ALWAYS AS (spec ->> '$.system.train_ratio') STORED,
    data_seed     INTEGER GENERATED ALWAYS AS (spec ->> '$.system.data_seed') STORED,
    terrain       TEXT    GENERATED ALWAYS AS (spec ->> '$.system.terrain') STORED,
    sleep_ms      INTEGER GENERATED ALWAYS AS (spec ->> '$.system.sleep_ms') STORED,
    metric_points INTEGER GENERATED ALWAYS AS (spec ->> '$.system.metric_points') STORED,
    fail          TEXT    GENERATED ALWAYS AS (spec ->> '$.system.fail') STORED,
    model         TEXT    GENERATED ALWAYS AS (spec ->> '$.model.kind') STORED,
    latent_ratio  REAL    GENERATED ALWAYS AS (spec ->> '$.model.latent_ratio') STORED,
    hidden        INTEGER GENERATED ALWAYS AS (spec ->> '$.model.hidden') STORED,
    layers        INTEGER GENERATED ALWAYS AS (spec ->> '$.model.layers') STORED,
    activation    TEXT    GENERATED ALWAYS AS (spec ->> '$.model.activation') STORED,
    latent_weight REAL    GENERATED ALWAYS AS (spec ->> '$.model.latent_weight') STORED,
    epochs        INTEGER GENERATED ALWAYS AS (spec ->> '$.training.epochs') STORED,
    batch_size    INTEGER GENERATED ALWAYS AS (spec ->> '$.training.batch_size') STORED,
    lr            REAL    GENERATED ALWAYS AS (spec ->> '$.training.lr') STORED,
    horizon       INTEGER GENERATED ALWAYS AS (spec ->> '$.training.horizon') STORED,
    eval_horizon  INTEGER GENERATED ALWAYS AS (spec ->> '$.training.eval_horizon') STORED,
    test_horizon  INTEGER GENERATED ALWAYS AS (spec ->> '$.training.test_horizon') STORED,
    patience      INTEGER GENERATED ALWAYS AS (spec ->> '$.training.patience') STORED,
    val_every     INTEGER GENERATED ALWAYS AS (spec ->> '$.training.val_every') STORED,
    created_at    INTEGER NOT NULL,
    updated_at    INTEGER NOT NULL,
    path          TEXT    GENERATED ALWAYS AS (spec ->> '$.system.path') VIRTUAL,
    train_trajectories TEXT GENERATED ALWAYS AS (spec ->> '$.system.train_trajectories') VIRTUAL,
    precision     TEXT    GENERATED ALWAYS AS (coalesce(spec ->> '$.training.precision', 'f32')) VIRTUAL,
    model_bytes   INTEGER GENERATED ALWAYS AS (spec ->> '$.system.model_bytes') VIRTUAL,
    checkpoint_every INTEGER GENERATED ALWAYS AS (spec ->> '$.training.checkpoint_every') VIRTUAL,
    needs_bf16    INTEGER NOT NULL DEFAULT 0 CHECK (needs_bf16 IN (0, 1)),
    mem_bytes     INTEGER,
    dataset       TEXT,
    est_seconds   REAL CHECK (est_seconds IS NULL OR est_seconds >= 0),
    -- A search's trial: the bracket it competes in and its number there (NULL: a grid's job).
    bracket       INTEGER,
    trial         INTEGER,
    -- The rung (0-based) its next lease pauses at; past the last, it runs to its end.
    rung          INTEGER NOT NULL DEFAULT 0 CHECK (rung >= 0),
    -- Pruned at this rung: its next lease ends training there and tests the model.
    pruned_rung   INTEGER,
    UNIQUE (sweep_id, config_hash, seed)
);
INSERT INTO jobs_v9 (id, sweep_id, config_hash, seed, status, attempts, lost_attempts, error, spec,
                     created_at, updated_at, needs_bf16, mem_bytes, dataset, est_seconds)
    SELECT id, sweep_id, config_hash, seed, status, attempts, lost_attempts, error, spec,
           created_at, updated_at, needs_bf16, mem_bytes, dataset, est_seconds
    FROM jobs;
DROP TABLE jobs;
ALTER TABLE jobs_v9 RENAME TO jobs;
CREATE INDEX jobs_by_status ON jobs (status, id);
CREATE INDEX jobs_by_sweep ON jobs (sweep_id, status, updated_at);
CREATE INDEX jobs_queued_by_memory ON jobs (status, mem_bytes);
CREATE INDEX jobs_queued_by_bf16 ON jobs (status, needs_bf16);
CREATE INDEX jobs_queued_by_dataset ON jobs (status, dataset);
CREATE INDEX jobs_by_bracket ON jobs (sweep_id, bracket, trial) WHERE bracket IS NOT NULL;

ALTER TABLE sweeps ADD COLUMN prune TEXT CHECK (prune IS NULL OR json_valid(prune));

-- A trial's stop at a rung (reported by the attempt that reached it) and the decision taken
-- there, once, with its basis (dha_proto::search::Basis: the rule, the value, the threshold,
-- the earlier trials it was compared with).
CREATE TABLE rungs (
    job_id      INTEGER NOT NULL REFERENCES jobs (id),
    rung        INTEGER NOT NULL CHECK (rung >= 0),
    -- Validation checks made, and the epoch of the last.
    checks      INTEGER NOT NULL,
    epoch       INTEGER NOT NULL,
    attempt     INTEGER NOT NULL,
    -- The pruning metric there; NULL stands for NaN.
    value       REAL,
    metrics     TEXT    NOT NULL CHECK (json_valid(metrics)),
    reported_at INTEGER NOT NULL,
    decision    TEXT    CHECK (decision IS NULL OR decision IN ('promote', 'prune')),
    basis       TEXT    CHECK (basis IS NULL OR json_valid(basis)),
    decided_at  INTEGER,
    PRIMARY KEY (job_id, rung)
) WITHOUT ROWID;
COMMIT;
PRAGMA foreign_keys = ON;
