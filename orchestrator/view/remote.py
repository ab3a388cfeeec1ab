"""A view of a run elsewhere, through its zenoh router: `fluidswarm view --connect` (the
run must answer within 5 s) and `fluidswarm deploy --view` (waits in a thread until the
orchestrator's container answers, then serves)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import zenoh

from fluidswarm.common import zenohconf
from fluidswarm.common.errors import EmulationError
from fluidswarm.orchestrator.view.address import announce
from fluidswarm.orchestrator.view.server import ViewServer
from fluidswarm.orchestrator.view.sources import SCENE_TIMEOUT_S, LiveSource, fetch_scene


def open_remote(
    endpoint: str,
    run: str,
    wait_s: float = SCENE_TIMEOUT_S,
    user: str | None = None,
    password: str | None = None,
) -> tuple[zenoh.Session, LiveSource]:
    """A client session of the router at `endpoint` and the live source of run `run`;
    EmulationError if no router answers, or the run's scene does not come within wait_s.
    Credentials default to $FLUIDSWARM_USER / $FLUIDSWARM_PASSWORD (zenohconf)."""
    try:
        conf = zenohconf.client_config(
            [endpoint], timeout_ms=int(wait_s * 1000), user=user, password=password
        )
        session = zenoh.open(conf)
    except (zenoh.ZError, ValueError) as err:
        raise EmulationError(f"no zenoh router answers at {endpoint}: {err}") from None
    try:
        scene = fetch_scene(session, run, endpoint, wait_s)
        return session, LiveSource(session, run, scene)
    except BaseException:
        session.close()
        raise


class BackgroundView:
    """Serves the view of run `run` at `endpoint` on host:port as soon as its orchestrator
    answers (it may take minutes to start), until stop(); `say` tells where, or why not."""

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
        user, password = self.credentials
        while not self._stop.is_set():
            try:
                session, source = open_remote(self.endpoint, self.run, 5.0, user, password)
                break
            except EmulationError:
                continue  # not up yet: ask again
        else:
            return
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
            session.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)
