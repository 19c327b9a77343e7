"""A Python client of the APRiL Lab dashboard: runs, metrics and the Compare table as pandas frames.

    import april_client as ac
    ids = ac.sweep({"perception.omega": [0, 1], "seed": [0, 1]}, base={"input": "perceived"},
                   overrides=ac.SMOKE, group="omega")
    ac.wait(ids)                       # a tqdm bar fed by the server's event stream
    ac.runs(group="omega")             # one row a run: page columns, finals, config as perception.n …
    ac.metrics(ids[0], keys="rl/avg_len")
    ac.compare("omega")                # the Compare page's table, intervals from the server
    ac.claim(a=[...], b=[...])         # "A < B", its 95% interval and verdict, judged by the server

The module functions use one :class:`Client` made from ``$APRIL_URL`` (default the local dashboard,
http://127.0.0.1:8000) and ``$APRIL_TOKEN``; make your own ``Client(url, token)`` for another.

Why a package of its own, not ``april.client``: it is typed by the server's pydantic models
(``server.models``, ``server.compare``), and dependencies point ``web → server → april`` — the core
never imports the server. The client sits beside the web page, above the server (docs/client.md).
pandas, pyarrow and matplotlib come with the ``client`` extra (``pip install 'april-lab[client]'``).
"""

from __future__ import annotations

from typing import Any

from april_client.client import (
    DEFAULT_URL,
    SMOKE,
    AuthError,
    Client,
    ClientError,
    InvalidRequest,
    NotFound,
)

__all__ = [
    "DEFAULT_URL", "SMOKE", "AuthError", "Client", "ClientError", "InvalidRequest", "NotFound", "default",
    "runs", "run", "metrics", "episodes", "compare", "claim", "launch", "sweep", "wait", "cancel",
]  # fmt: skip

_default: Client | None = None


def default() -> Client:
    """The client the module functions use (made on first use from ``$APRIL_URL`` / ``$APRIL_TOKEN``)."""
    global _default
    if _default is None:
        _default = Client()
    return _default


def runs(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.runs` on the default client."""
    return default().runs(*args, **kw)


def run(run_id: int) -> Any:
    """:meth:`Client.run` on the default client."""
    return default().run(run_id)


def metrics(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.metrics` on the default client."""
    return default().metrics(*args, **kw)


def episodes(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.episodes` on the default client."""
    return default().episodes(*args, **kw)


def compare(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.compare` on the default client."""
    return default().compare(*args, **kw)


def claim(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.claim` on the default client."""
    return default().claim(*args, **kw)


def launch(*args: Any, **kw: Any) -> int:
    """:meth:`Client.launch` on the default client."""
    return default().launch(*args, **kw)


def sweep(*args: Any, **kw: Any) -> list[int]:
    """:meth:`Client.sweep` on the default client."""
    return default().sweep(*args, **kw)


def wait(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.wait` on the default client."""
    return default().wait(*args, **kw)


def cancel(*args: Any, **kw: Any) -> Any:
    """:meth:`Client.cancel` on the default client."""
    return default().cancel(*args, **kw)
