"""The job queue: a dispatcher claims queued runs from the database and hands them to an executor."""
