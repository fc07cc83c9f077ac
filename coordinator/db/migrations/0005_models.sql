-- Version 5: trained models, stored content-addressed. A model file (safetensors, see
-- docs/model-format.md) is stored once per distinct content, whichever results name it; a
-- result names the model its metrics were computed with. Result and model are written in one
-- transaction, so neither is ever visible without the other.
CREATE TABLE models (
    sha256     TEXT    PRIMARY KEY CHECK (length(sha256) = 64),
    size       INTEGER NOT NULL CHECK (size = length(data)),
    data       BLOB    NOT NULL,
    created_at INTEGER NOT NULL
);

ALTER TABLE results ADD COLUMN model_sha256 TEXT REFERENCES models (sha256);
-- The largest |eigenvalue| of the Koopman operator: above 1 its forecasts grow without bound.
ALTER TABLE results ADD COLUMN spectral_radius REAL;
CREATE INDEX results_by_model ON results (model_sha256) WHERE model_sha256 IS NOT NULL;

-- No-op jobs (tests, benchmarks) may deliver a stand-in model of this many bytes.
ALTER TABLE jobs ADD COLUMN model_bytes INTEGER GENERATED ALWAYS AS (spec ->> '$.system.model_bytes') VIRTUAL;
