-- Version 7: heterogeneous clusters. What each job needs of the worker that runs it (estimated
-- when it is submitted, from its spec), what each worker offers (told in its hello), the
-- attempts a worker gave back because it cannot run the job (its machine, not the job), and
-- where each result was computed.

-- bf16 products (AMX or AVX-512 BF16).
ALTER TABLE jobs ADD COLUMN needs_bf16 INTEGER NOT NULL DEFAULT 0 CHECK (needs_bf16 IN (0, 1));
-- The estimated peak memory in bytes (dha_proto::memory); NULL for a job submitted before
-- this version until the coordinator fills it in when it opens the database.
ALTER TABLE jobs ADD COLUMN mem_bytes INTEGER;
-- The dataset directory a worker must have under its data directory (NULL: none).
ALTER TABLE jobs ADD COLUMN dataset TEXT;
CREATE INDEX jobs_queued_by_memory ON jobs (status, mem_bytes);
CREATE INDEX jobs_queued_by_bf16 ON jobs (status, needs_bf16);
CREATE INDEX jobs_queued_by_dataset ON jobs (status, dataset);

-- dha_proto::Capabilities as JSON (NULL: a worker row of an older release).
ALTER TABLE workers ADD COLUMN capabilities TEXT CHECK (capabilities IS NULL OR json_valid(capabilities));

-- Set when the worker could not run the job (outcome 'released'): why. Such a job is not
-- leased to that worker again, and the attempt does not count towards max_attempts.
ALTER TABLE attempts ADD COLUMN unfit TEXT;
CREATE INDEX attempts_unfit ON attempts (job_id) WHERE unfit IS NOT NULL;

-- dha_proto::Provenance of the attempt that computed the result (NULL: an older release).
ALTER TABLE results ADD COLUMN host TEXT;
ALTER TABLE results ADD COLUMN release TEXT;
ALTER TABLE results ADD COLUMN isa TEXT;
ALTER TABLE results ADD COLUMN threads INTEGER;
