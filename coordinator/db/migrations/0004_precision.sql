-- Version 4: the precision of the training step's products (training.precision). Specs of f32
-- jobs leave it out (their identity, config_hash, predates it), so the column reads 'f32' then.
ALTER TABLE jobs ADD COLUMN precision TEXT GENERATED ALWAYS AS (coalesce(spec ->> '$.training.precision', 'f32')) VIRTUAL;
