-- Version 8: each job's estimated seconds on one slot (dha estimate, computed by the client that
-- submitted its sweep from a calibration of that machine); NULL when the client sent none. The
-- dashboard's time left counts it for jobs that have not started.
ALTER TABLE jobs ADD COLUMN est_seconds REAL CHECK (est_seconds IS NULL OR est_seconds >= 0);
