-- Version 3: the dashboard's progress of a sweep (jobs per status, the last update, the jobs
-- done in the last minute) reads this index alone instead of every job row of the sweep. It
-- extends `jobs_by_sweep (sweep_id, status)`, which it replaces.
DROP INDEX jobs_by_sweep;
CREATE INDEX jobs_by_sweep ON jobs (sweep_id, status, updated_at);
