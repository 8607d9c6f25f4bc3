"""Files on disk: atomic writes and tables, and the run directory's contract
(manifest, verification, locks)."""
