"""``python -m server``: the same as ``april serve`` (settings from ``APRIL_*``)."""

from server.main import serve

if __name__ == "__main__":
    serve()
