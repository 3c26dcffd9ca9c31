"""Start the explorer for ``preafford explore``: load the model, build the world, serve.

:func:`serve` blocks until Ctrl-C or SIGTERM and then closes the recording (its footer is
written) and the server. :func:`prepare` does everything up to serving, so tests and the
benchmark can drive the same app in-process.
"""

from __future__ import annotations

import ipaddress
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Hosts that only this machine can reach.
LOOPBACK_NAMES = ("localhost",)
#: Wildcard addresses: the URL printed for them uses 127.0.0.1.
ANY_HOST = ("0.0.0.0", "::")
#: The main thread sleeps in slices this long (s) waiting for Ctrl-C / SIGTERM.
IDLE_SLEEP_S = 0.5


@dataclass(frozen=True)
class ExploreOptions:
    """What ``preafford explore`` was asked for."""

    scene: str = "edge"
    category: str = "tablet"
    seed: int = 0
    object_file: Path | None = None
    model: Path | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    recording: Path | None = None
    recordings_dir: Path = Path("recordings")


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable only from this machine."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_policy(model: Path | None) -> Any:
    """The policy at ``model``, or the shipped default. ValueError with a clear message."""
    from preafford.policy import DEFAULT_MODEL, PreAffordPolicy

    try:
        return PreAffordPolicy.load(model)
    except FileNotFoundError as exc:
        if model is None:
            raise ValueError(
                f"no default model at {DEFAULT_MODEL} yet: train one "
                "(preafford pipeline ...) or pass --model PATH"
            ) from exc
        raise ValueError(str(exc)) from exc


def prepare(options: ExploreOptions, server: Any = None) -> tuple[Any, Any, Any]:
    """(server, controller, app) ready to serve; raises ValueError / RecordingError."""
    from explorer.app import ExplorerApp, make_server
    from explorer.controller import Controller, load_recording

    session = load_recording(options.recording) if options.recording is not None else None
    policy = load_policy(options.model)
    controller = Controller(
        policy,
        options.scene,
        options.category,
        options.seed,
        object_file=options.object_file,
        recordings_dir=options.recordings_dir,
        meta={"model": str(options.model) if options.model else "default"},
        recording=session,
    )
    server = server or make_server(options.host, options.port)
    return server, controller, ExplorerApp(server, controller)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _echo(message: str, err: bool = False) -> None:
    print(message, file=sys.stderr if err else sys.stdout, flush=True)


def serve(options: ExploreOptions, echo: Callable[..., None] = _echo) -> None:
    """Serve until Ctrl-C / SIGTERM; prints the real URL (viser moves to port + 1 if busy)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_interrupt)
    server, controller, _app = prepare(options)
    try:
        if not is_loopback(options.host):
            echo(
                f"warning: listening on {options.host}: anyone who can reach this address "
                "can use the explorer, and it has no authentication",
                err=True,
            )
        shown = "127.0.0.1" if options.host in ANY_HOST else options.host
        echo(f"PreAfford Explorer: http://{shown}:{server.get_port()}")
        recording = controller.recording_path
        echo(
            f"recording to {recording}" if recording else "browsing the recording",
            err=True,
        )
        echo("Ctrl-C to stop", err=True)
        while True:
            time.sleep(IDLE_SLEEP_S)
    except KeyboardInterrupt:
        pass
    finally:
        controller.close()
        server.stop()
