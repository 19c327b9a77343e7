"""A minimal viser client in Python: speaks viser 1.1.1's websocket protocol without a browser.

The benchmark (and a few tests) drive the viewer through this client exactly as a browser tab
does over the wire: it connects with the ``viser-v<version>`` subprotocol, reports a camera
(which is when viser counts a client as connected), answers localStorage reads (so it can pose as
a tab opened at ``?run=…&episode=…``), keeps the GUI components it is sent, and sends GUI updates
(slider moves, button clicks) and transform-control drags (the message a gizmo drag sends). Incoming windows are decoded from viser's wire format: two
little-endian u64 lengths, a zstd-compressed msgpack payload, then 8-byte-aligned binary buffers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import viser
import zstandard
from viser import _messages as vm
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect


@dataclass
class GuiComponent:
    """One GUI element as the client knows it: its type, label, value and latest props."""

    uuid: str
    type: str
    label: str
    value: Any
    props: dict[str, Any] = field(default_factory=dict)
    updated_at: float = 0.0  # perf_counter of the last update received
    updates: int = 0


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """The messages of one server → client window (see module doc), binary buffers as bytes."""
    size = int.from_bytes(raw[0:8], "little")
    clen = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + clen], max_output_size=size)
    payload = msgspec.msgpack.decode(inner)
    offset = 16 + clen
    buffers: list[bytes] = []
    for n in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(raw[offset : offset + n])
        offset += n

    def fill(v: Any) -> Any:
        if isinstance(v, dict):
            if "__binary_index" in v and "dtype" in v:
                return buffers[v["__binary_index"]]
            return {k: fill(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fill(x) for x in v]
        return v

    return [fill(m) for m in payload["messages"]]


class ViserWsClient:
    """A connected viser client (see module doc). Use as a context manager."""

    def __init__(
        self, url: str, *, search: str = "", timeout: float = 10.0, headers: dict[str, str] | None = None
    ) -> None:
        """``headers``: sent with the websocket's opening request (viser's own port asks for the
        viewer's secret header: ``ViewerHandle.headers``)."""
        self.url = url.replace("http://", "ws://")
        self.search = search
        self.gui: dict[str, GuiComponent] = {}
        self.scene_updates: dict[str, int] = {}
        self.transform_controls: dict[str, str] = {}  # gizmo name → its owner (the scope it belongs to)
        self.received = 0
        self._cond = threading.Condition()
        self._listeners: list[Callable[[dict[str, Any], float], None]] = []
        self._ws: ClientConnection = connect(
            self.url,
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            max_size=None,
            compression=None,
            open_timeout=timeout,
            additional_headers=headers or None,
        )
        self._closed = False
        self._thread = threading.Thread(target=self._recv_loop, name="viser-wsclient", daemon=True)
        self._thread.start()
        self.send(
            vm.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, 0.0, 1.0),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=480,
                image_width=640,
                look_at=(0.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    def __enter__(self) -> ViserWsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._closed = True
        self._ws.close()
        self._thread.join(timeout=5.0)

    # --- sending ------------------------------------------------------------------------------
    def send(self, message: vm.Message) -> None:
        self._ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def set_value(self, label: str, value: Any) -> float:
        """Move the GUI input labelled ``label`` to ``value`` (as a drag in the page does); returns
        the perf_counter time it was sent."""
        comp = self.find(label)
        comp.value = value
        t = time.perf_counter()
        self.send(vm.GuiUpdateMessage(comp.uuid, {"value": value}))
        return t

    def click(self, label: str, option: str | None = None) -> None:
        """Click a button (or one option of a button group)."""
        comp = self.find(label)
        self.send(vm.GuiUpdateMessage(comp.uuid, {"value": True if option is None else option}))

    def drag(self, name: str, position: tuple[float, float, float]) -> float:
        """Move the transform control ``name`` to ``position`` as a drag step in the page does (viser's
        ``TransformControlsUpdateMessage``, echoing the gizmo's owner); returns when it was sent."""
        if name not in self.transform_controls:
            raise KeyError(f"wsclient: no transform control {name!r}; have {sorted(self.transform_controls)}")
        msg = vm.TransformControlsUpdateMessage(
            name=name,
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=tuple(float(v) for v in position),  # type: ignore[arg-type]
            owner=self.transform_controls[name],
        )
        t = time.perf_counter()
        self.send(msg)
        return t

    # --- reading ------------------------------------------------------------------------------
    def find(self, label: str) -> GuiComponent:
        for comp in list(self.gui.values()):
            if comp.label == label:
                return comp
        raise KeyError(
            f"wsclient: no GUI element labelled {label!r}; have {sorted(c.label for c in self.gui.values())}"
        )

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 10.0, what: str = "condition") -> None:
        deadline = time.perf_counter() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.perf_counter()
                if left <= 0:
                    raise TimeoutError(f"wsclient: timed out after {timeout:.1f}s waiting for {what}")
                self._cond.wait(min(left, 0.1))

    def listen(self, fn: Callable[[dict[str, Any], float], None]) -> None:
        """Call ``fn(message, arrival_perf_counter)`` for every message from now on."""
        self._listeners.append(fn)

    def _recv_loop(self) -> None:
        while not self._closed:
            try:
                raw = self._ws.recv()
            except (ConnectionClosed, OSError):
                break
            now = time.perf_counter()
            if not isinstance(raw, bytes):
                continue
            for msg in decode_window(raw):
                self._handle(msg, now)
            with self._cond:
                self.received += 1
                self._cond.notify_all()

    def _handle(self, msg: dict[str, Any], now: float) -> None:
        kind = msg.get("type", "")
        if kind.startswith("Gui") and kind.endswith("Message") and "uuid" in msg and "props" in msg:
            props = msg.get("props") or {}
            self.gui[msg["uuid"]] = GuiComponent(
                msg["uuid"], kind, str(props.get("label", "")), msg.get("value"), dict(props), now
            )
        elif kind == "GuiUpdateMessage":
            comp = self.gui.get(msg["uuid"])
            if comp is not None:
                upd = msg.get("updates", {})
                if "value" in upd:
                    comp.value = upd["value"]
                comp.props.update({k: v for k, v in upd.items() if k != "value"})
                comp.updated_at, comp.updates = now, comp.updates + 1
        elif kind == "TransformControlsMessage":
            self.transform_controls[msg.get("name", "")] = str(msg.get("owner", ""))
        elif kind == "RemoveSceneNodeMessage":
            self.transform_controls.pop(msg.get("name", ""), None)
        elif kind == "GuiRemoveMessage":
            self.gui.pop(msg.get("uuid", ""), None)
        elif kind == "SceneNodeUpdateMessage" or kind in ("SetPositionMessage", "SetOrientationMessage"):
            name = msg.get("name", "")
            self.scene_updates[name] = self.scene_updates.get(name, 0) + 1
        elif kind == "LocalStorageGetItemRequestMessage":
            self.send(
                vm.LocalStorageGetItemResponseMessage(
                    value=self.search, error=None, request_uuid=msg["request_uuid"]
                )
            )
        for fn in list(self._listeners):
            fn(msg, now)
