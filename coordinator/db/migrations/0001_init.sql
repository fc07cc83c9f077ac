-- dha results database, version 1. Times are unix milliseconds (INTEGER).
-- The coordinator is the only writer; readers (dha results, the figure renderer) open it
-- read-only. Parameter columns of `jobs` are generated from `spec`, so they cannot disagree.

CREATE TABLE sweeps (
    id           INTEGER PRIMARY KEY,
    name         TEXT    NOT NULL UNIQUE,
    description  TEXT,
    file_name    TEXT    NOT NULL,
    source       TEXT    NOT NULL,
    max_attempts INTEGER NOT NULL CHECK (max_attempts >= 1),
    created_at   INTEGER NOT NULL
);

CREATE TABLE workers (
    id         TEXT    PRIMARY KEY,
    host       TEXT    NOT NULL,
    pid        INTEGER NOT NULL,
    slots      INTEGER NOT NULL,
    release    TEXT    NOT NULL,
    first_seen INTEGER NOT NULL,
    last_seen  INTEGER NOT NULL,
    alive      INTEGER NOT NULL DEFAULT 1 CHECK (alive IN (0, 1))
);

CREATE TABLE jobs (
    id            INTEGER PRIMARY KEY,
    sweep_id      INTEGER NOT NULL REFERENCES sweeps (id),
    config_hash   TEXT    NOT NULL,
    seed          INTEGER NOT NULL,
    status        TEXT    NOT NULL DEFAULT 'queued'
                  CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled')),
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
    UNIQUE (sweep_id, config_hash, seed)
);
CREATE INDEX jobs_by_status ON jobs (status, id);
CREATE INDEX jobs_by_sweep ON jobs (sweep_id, status);

CREATE TABLE attempts (
    job_id     INTEGER NOT NULL REFERENCES jobs (id),
    attempt    INTEGER NOT NULL CHECK (attempt >= 1),
    worker_id  TEXT    NOT NULL REFERENCES workers (id),
    started_at INTEGER NOT NULL,
    -- The lease ends here unless renewed.
    deadline   INTEGER NOT NULL,
    ended_at   INTEGER,
    -- NULL while the attempt runs.
    outcome    TEXT CHECK (outcome IN
               ('done', 'failed', 'released', 'expired', 'lost', 'cancelled', 'superseded')),
    error      TEXT,
    PRIMARY KEY (job_id, attempt)
) WITHOUT ROWID;
CREATE INDEX attempts_open_by_deadline ON attempts (deadline) WHERE outcome IS NULL;
CREATE INDEX attempts_by_worker ON attempts (worker_id, outcome);

CREATE TABLE metrics (
    job_id  INTEGER NOT NULL,
    attempt INTEGER NOT NULL,
    step    INTEGER NOT NULL,
    name    TEXT    NOT NULL,
    -- NULL stands for NaN.
    value   REAL,
    PRIMARY KEY (job_id, attempt, step, name),
    FOREIGN KEY (job_id, attempt) REFERENCES attempts (job_id, attempt)
) WITHOUT ROWID;

CREATE TABLE results (
    job_id             INTEGER PRIMARY KEY REFERENCES jobs (id),
    attempt            INTEGER NOT NULL,
    worker_id          TEXT    NOT NULL,
    state_pred_loss    REAL,
    mse                REAL,
    epochs             INTEGER NOT NULL,
    best_epoch         INTEGER NOT NULL,
    best_val_loss      REAL,
    train_seconds      REAL,
    params             INTEGER NOT NULL,
    state_dim          INTEGER NOT NULL,
    latent_dim         INTEGER NOT NULL,
    hidden             INTEGER NOT NULL,
    dt                 REAL,
    pred_loss_per_step TEXT    NOT NULL CHECK (json_valid(pred_loss_per_step)),
    eigenvalues        TEXT    NOT NULL CHECK (json_valid(eigenvalues)),
    observables        TEXT    NOT NULL CHECK (json_valid(observables)),
    energy             TEXT    CHECK (energy IS NULL OR json_valid(energy)),
    result             TEXT    NOT NULL CHECK (json_valid(result)),
    completed_at       INTEGER NOT NULL,
    FOREIGN KEY (job_id, attempt) REFERENCES attempts (job_id, attempt)
);
