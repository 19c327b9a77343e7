"""The REST API under ``/api``: one router per resource in ``routes/``."""
