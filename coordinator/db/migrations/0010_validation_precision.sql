-- Version 10: the precision of the validation pass's products (training.validation_precision).
-- Specs that validate in f32 leave it out (their identity, config_hash, predates it), so the
-- column reads 'f32' then.
ALTER TABLE jobs ADD COLUMN validation_precision TEXT GENERATED ALWAYS AS (coalesce(spec ->> '$.training.validation_precision', 'f32')) VIRTUAL;
