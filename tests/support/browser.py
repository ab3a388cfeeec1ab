"""A headless chromium driven by selenium, for the view's browser tests and benchmark:
Debian's chromium and chromedriver, a fresh profile, nothing that reaches the network."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from procscan import processes_with

FLAGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--window-size=1280,900",
)  # fmt: skip


@contextlib.contextmanager
def chromium(nice: int = 0, extra: tuple[str, ...] = ()) -> Iterator[Any]:
    """A selenium WebDriver of a fresh headless chromium; quit (and its profile deleted)
    on leaving. nice > 0: the browser runs at that niceness (it yields the cores to an
    emulation on the same machine); `extra`: flags added to FLAGS (a later flag wins)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="fluidswarm-chromium-")
    options = webdriver.ChromeOptions()
    binary = shutil.which("chromium") or "/usr/bin/chromium"
    if nice > 0:
        wrapper = Path(profile).with_suffix(".sh")
        wrapper.write_text(f'#!/bin/sh\nexec nice -n {nice} {binary} "$@"\n')
        wrapper.chmod(0o755)
        binary = str(wrapper)
    options.binary_location = binary
    for flag in (*FLAGS, *extra, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    service = Service(executable_path=shutil.which("chromedriver") or "/usr/bin/chromedriver")
    driver = None
    try:
        driver = webdriver.Chrome(service=service, options=options)
        yield driver
    finally:
        if driver is not None:
            driver.quit()
        _kill_browsers_of(profile)  # a browser whose session failed is left running
        shutil.rmtree(profile, ignore_errors=True)
        Path(profile).with_suffix(".sh").unlink(missing_ok=True)


def _kill_browsers_of(profile: str) -> None:
    """SIGKILL every process started with --user-data-dir=`profile` (ours alone)."""
    for pid in processes_with(f"--user-data-dir={profile}"):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def view_state(driver: Any) -> dict[str, Any]:
    """The page's window.fluidswarmView (docs/view.md), without its scene."""
    return driver.execute_script(
        "const v = window.fluidswarmView; if (!v) return null;"
        "const {scene, ...rest} = v; return rest;"
    )


def wait_for(driver: Any, ok: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any]:
    """The page's state once ok(state) holds; AssertionError with the last state if it
    does not within `timeout` seconds."""
    end = time.monotonic() + timeout
    state: dict[str, Any] | None = None
    while time.monotonic() < end:
        state = view_state(driver)
        if state is not None and ok(state):
            return state
        time.sleep(0.1)
    raise AssertionError(f"the page did not get there in {timeout:g} s: {state}")


def fluidswarm(*argv: str) -> subprocess.Popen:
    """`fluidswarm ARGV...` as a child of this interpreter, its output in one pipe."""
    return subprocess.Popen(
        [sys.executable, "-m", "fluidswarm.orchestrator.cli", *argv],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def wait_until_served(url: str, proc: subprocess.Popen, timeout: float = 120) -> None:
    """Until `url` answers; AssertionError with the child's output if it exits first or
    nothing answers within `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            output = proc.stdout.read() if proc.stdout else ""
            raise AssertionError(f"exited with {proc.returncode}: {output}")
        try:
            urllib.request.urlopen(url, timeout=2).read()
            return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"{url} did not answer within {timeout:g} s")
