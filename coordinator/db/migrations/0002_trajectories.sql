-- Version 2: parameters of recorded-trajectory datasets (system kind `trajectories`).
-- Generated columns added by ALTER TABLE must be VIRTUAL; they read the spec like the others.
ALTER TABLE jobs ADD COLUMN path TEXT GENERATED ALWAYS AS (spec ->> '$.system.path') VIRTUAL;
ALTER TABLE jobs ADD COLUMN train_trajectories TEXT GENERATED ALWAYS AS (spec ->> '$.system.train_trajectories') VIRTUAL;
