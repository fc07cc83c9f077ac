-- Version 6: training checkpoints, so a job whose attempt was lost (a killed or preempted
-- worker, an expired lease) continues where it was instead of starting over. One row per job:
-- its newest checkpoint, replaced in one statement (a coordinator killed while writing keeps
-- the one before), deleted once the job is done or failed.
CREATE TABLE checkpoints (
    job_id      INTEGER PRIMARY KEY REFERENCES jobs (id),
    -- The attempt that saved it, and the epochs it holds (mid_epoch: part of the next too).
    attempt     INTEGER NOT NULL,
    epochs_done INTEGER NOT NULL,
    mid_epoch   INTEGER NOT NULL CHECK (mid_epoch IN (0, 1)),
    sha256      TEXT    NOT NULL CHECK (length(sha256) = 64),
    size        INTEGER NOT NULL CHECK (size = length(data)),
    data        BLOB    NOT NULL,
    created_at  INTEGER NOT NULL
);

-- An attempt that continued from a checkpoint: the attempt that saved it and its epochs (the
-- epochs this attempt did not train again); why a checkpoint it was handed was not used.
ALTER TABLE attempts ADD COLUMN resumed_from INTEGER;
ALTER TABLE attempts ADD COLUMN resumed_epoch INTEGER;
ALTER TABLE attempts ADD COLUMN resume_note TEXT;

ALTER TABLE jobs ADD COLUMN checkpoint_every INTEGER GENERATED ALWAYS AS (spec ->> '$.training.checkpoint_every') VIRTUAL;
