"""A view of a run elsewhere, through its zenoh router: `fluidswarm view --connect` (the
run must answer within 5 s) and `fluidswarm deploy --view` (waits in a thread, on one
session, until the orchestrator's container answers, then serves)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import zenoh

from fluidswarm.common import zenohconf
from fluidswarm.common.errors import EmulationError
from fluidswarm.orchestrator.view.address import announce
from fluidswarm.orchestrator.view.server import ViewServer
from fluidswarm.orchestrator.view.sources import SCENE_TIMEOUT_S, LiveSource, fetch_scene

ASK_EVERY_S = 5.0
"""BackgroundView: how long one attempt waits for the router, then for the scene, before
it asks again (s); so also how long stop() may take to be noticed while waiting."""


def open_client(
    endpoint: str, wait_s: float, user: str | None = None, password: str | None = None
) -> zenoh.Session:
    """A client session of the router at `endpoint`; EmulationError if none answers
    within wait_s (s). Credentials default to $FLUIDSWARM_USER / $FLUIDSWARM_PASSWORD
    (zenohconf)."""
    try:
        conf = zenohconf.client_config(
            [endpoint], timeout_ms=int(wait_s * 1000), user=user, password=password
        )
        return zenoh.open(conf)
    except (zenoh.ZError, ValueError) as err:
        raise EmulationError(f"no zenoh router answers at {endpoint}: {err}") from None


def open_remote(
    endpoint: str,
    run: str,
    wait_s: float = SCENE_TIMEOUT_S,
    user: str | None = None,
    password: str | None = None,
) -> tuple[zenoh.Session, LiveSource]:
    """A client session of the router at `endpoint` and the live source of run `run`;
    EmulationError if no router answers, or the run's scene does not come within wait_s
    (s). Credentials default to $FLUIDSWARM_USER / $FLUIDSWARM_PASSWORD (zenohconf)."""
    session = open_client(endpoint, wait_s, user, password)
    try:
        scene = fetch_scene(session, run, endpoint, wait_s)
        return session, LiveSource(session, run, scene)
    except BaseException:
        session.close()
        raise


class BackgroundView:
    """Serves the view of run `run` at `endpoint` on host:port as soon as its orchestrator
    answers (it may take minutes to start), until stop(); `say` tells where, or why not.

    One client session waits for the orchestrator: opened once the router answers, then
    asked for the scene every ASK_EVERY_S until it comes (a session a try would cost the
    router a new client, its handshake and its credentials check each time)."""

    def __init__(
        self,
        endpoint: str,
        run: str,
        host: str,
        port: int,
        credentials: tuple[str, str],
        say: Callable[[str], None],
    ) -> None:
        self.endpoint, self.run, self.host, self.port = endpoint, run, host, port
        self.credentials, self.say = credentials, say
        self.url: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="deploy-view", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _serve(self) -> None:
        session = self._session()
        if session is None:
            return
        try:
            scene = self._scene(session)
            if scene is None:
                return
            source = LiveSource(session, self.run, scene)
            server = ViewServer(source, self.host, self.port)
            try:
                self.url = server.start()
                self.say(announce(self.url, self.host))
                self._stop.wait()
            except EmulationError as err:
                self.say(f"no view: {err}")
            finally:
                server.stop()
                source.close()
        finally:
            session.close()

    def _session(self) -> zenoh.Session | None:
        """A session of the router, once it answers (None: stopped before)."""
        user, password = self.credentials
        while not self._stop.is_set():
            try:
                return open_client(self.endpoint, ASK_EVERY_S, user, password)
            except EmulationError:
                continue  # the router is not up yet: ask again
        return None

    def _scene(self, session: zenoh.Session) -> dict[str, Any] | None:
        """The run's scene on `session`, once its orchestrator answers (None: stopped
        before)."""
        while not self._stop.is_set():
            try:
                return fetch_scene(session, self.run, self.endpoint, ASK_EVERY_S)
            except EmulationError:
                continue  # the orchestrator is not up yet: ask again on the same session
        return None

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)
