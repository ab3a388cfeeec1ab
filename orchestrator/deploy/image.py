"""The image of `fluidswarm deploy`: made from the fluidswarm this process runs, never
pulled (docs/deploy.md, "The image").

What runs is one of two installations:
- a wheel installed in site-packages (`pip install .`, from any folder): its files are
  the ones the distribution's RECORD lists under `fluidswarm/` and its `.dist-info`;
  deploy packs exactly those into a wheel again;
- a source checkout installed in editable mode (`pip install -e .`): its pyproject.toml,
  readme and the package folders that pyproject maps; deploy copies them into its cache
  and builds a wheel of the copy there (the checkout itself is never written to).

The image is tagged `fluidswarm:src-<fingerprint>`, a hash of those files, of the
versions of every installed distribution fluidswarm needs (pinned in the image too: the
containers run the host's numpy, zenoh, ...) and of the base image's id: a changed
installation gets a new image, an unchanged one reuses its image. The build context and
the wheels live in the cache folder ($FLUIDSWARM_DOCKER_CACHE, else
~/.cache/fluidswarm/docker): `wheels/` keeps the dependency wheels between builds, and
each build gets a temporary folder there, removed when it ends.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fluidswarm.orchestrator
from fluidswarm.docker import FOLDER as DOCKER_DIR

DIST = "fluidswarm"
LOCAL_BASE = "fluidswarm-base:bookworm-v2"
"""Made by docker/build-base.sh from Debian packages; the default base here."""
LOCAL_BASE_PYTHON = (3, 11)
"""The Python of LOCAL_BASE (Debian bookworm's python3)."""
IMAGE_REPO = "fluidswarm"
INSTALLATION_LABEL = "org.fluidswarm.installation"
"""Image label: the folder of the installation an image was built from. When a new image
is built, the older images of the same installation are removed (if unused), so each
installation (a checkout, a virtualenv) keeps one image and two do not evict each other."""
CACHE_ENV = "FLUIDSWARM_DOCKER_CACHE"
RECIPE = ("Dockerfile", ".dockerignore")
"""The files of fluidswarm.docker that make the build context, with wheels/."""
NOT_PACKED = {"RECORD", "INSTALLER", "REQUESTED", "direct_url.json"}
"""Files of an installed .dist-info that pip writes at install time: not in a wheel."""
SKIPPED_SUFFIXES = (".pyc", ".whl")
"""In a checkout's package folders, never part of the package (nor is __pycache__):
bytecode, and wheels an older deploy wrote into docker/wheels/."""
WHEEL_TIME = (1980, 1, 1, 0, 0, 0)
"""Every member of a packed wheel gets this time stamp: the same files, the same wheel."""


class DeployError(RuntimeError):
    """A build or docker step failed; the message says which and what it printed."""


def cache_dir() -> Path:
    """Where deploy keeps its build contexts and wheels."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "fluidswarm" / "docker"


@dataclass(frozen=True)
class Installation:
    """The fluidswarm files that run: where they are and what they are.

    where: the checkout's root, or the site-packages folder of an installed wheel;
    files: (path relative to `where`, which is also the path in a wheel for an installed
    one), sorted; dist: the installed distribution (its metadata and requirements)."""

    where: Path
    checkout: bool
    files: tuple[str, ...]
    dist: importlib.metadata.Distribution

    @classmethod
    def current(cls) -> Installation:
        """The installation this process imported fluidswarm from."""
        package = Path(fluidswarm.orchestrator.__file__).resolve().parent
        try:
            dist = importlib.metadata.distribution(DIST)
        except importlib.metadata.PackageNotFoundError:
            raise DeployError(f"{DIST} is not installed (pip install .): no metadata") from None
        if (package.parent / "pyproject.toml").is_file():
            return cls.of_checkout(package.parent, dist)
        installed = cls.of_wheel(dist)
        if (installed.where / "fluidswarm" / "orchestrator").resolve() != package:
            raise DeployError(
                f"fluidswarm is imported from {package}, but the installed distribution "
                f"{DIST} is at {installed.where}: cannot tell what to put in the image"
            )
        return installed

    @classmethod
    def of_checkout(cls, root: Path, dist: importlib.metadata.Distribution) -> Installation:
        """A source checkout: pyproject.toml, its readme, the folders it maps to packages."""
        project = tomllib.loads((root / "pyproject.toml").read_text())
        files = ["pyproject.toml"]
        readme = project.get("project", {}).get("readme")
        if isinstance(readme, str):
            files.append(readme)
        folders = project.get("tool", {}).get("setuptools", {}).get("package-dir", {}).values()
        for folder in sorted(set(folders)):
            for path in sorted((root / folder).rglob("*")):
                relative = path.relative_to(root)
                if path.is_file() and path.suffix not in SKIPPED_SUFFIXES:
                    if "__pycache__" not in relative.parts:
                        files.append(relative.as_posix())
        return cls(root, True, tuple(sorted(files)), dist)

    @classmethod
    def of_wheel(cls, dist: importlib.metadata.Distribution) -> Installation:
        """An installed wheel: what its RECORD lists under fluidswarm/ and its .dist-info."""
        if dist.files is None:
            raise DeployError(f"the installed {DIST} has no RECORD: cannot tell its files")
        info = dist_info_name(dist)
        files = []
        for f in dist.files:
            top = f.parts[0]
            if top == info and f.name in NOT_PACKED:
                continue
            if top in (DIST, info) and "__pycache__" not in f.parts and f.suffix != ".pyc":
                files.append(f.as_posix())
        where = Path(str(dist.locate_file(""))).resolve()
        return cls(where, False, tuple(sorted(files)), dist)

    def fingerprint(self, *extra: str) -> str:
        """A hash of the files (names and contents) and of `extra` (e.g. the pins and the
        base image's id): what identifies the image made from this installation."""
        h = hashlib.sha256(b"checkout\0" if self.checkout else b"wheel\0")
        for name in self.files:
            h.update(name.encode() + b"\0" + (self.where / name).read_bytes() + b"\0")
        for text in extra:
            h.update(text.encode() + b"\0")
        return h.hexdigest()[:12]

    def make_wheel(self, dest: Path, scratch: Path) -> Path:
        """A wheel of this installation in `dest` (made in `scratch` if it needs room)."""
        if not self.checkout:
            return pack_wheel(self.where, self.files, dest)
        for name in self.files:  # a copy, so that the build writes nothing into the checkout
            (scratch / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(self.where / name, scratch / name)
        pip = [sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check"]
        run([*pip, "--no-deps", "--wheel-dir", str(dest), str(scratch)])
        (wheel,) = dest.glob(f"{DIST}-*.whl")
        return wheel


def dist_info_name(dist: importlib.metadata.Distribution) -> str:
    """The name of the distribution's .dist-info folder, as its RECORD lists it."""
    for f in dist.files or ():
        if f.parts[0].endswith(".dist-info") and f.name == "METADATA":
            return f.parts[0]
    raise DeployError(f"the installed {DIST} has no .dist-info/METADATA in its RECORD")


def pack_wheel(where: Path, files: Iterable[str], dest: Path) -> Path:
    """Pack installed files (paths relative to site-packages, one .dist-info among them)
    into a wheel with a fresh RECORD; the same files give the same bytes."""
    files = sorted(files)
    info = next(name.split("/")[0] for name in files if name.endswith(".dist-info/METADATA"))
    if f"{info}/WHEEL" not in files:
        raise DeployError(f"{where / info} has no WHEEL file: not installed from a wheel")
    name_version = info.removesuffix(".dist-info")
    dest.mkdir(parents=True, exist_ok=True)
    wheel = dest / f"{name_version}-py3-none-any.whl"
    record = []
    with zipfile.ZipFile(wheel, "w", zipfile.ZIP_DEFLATED) as z:
        for name in files:
            data = (where / name).read_bytes()
            z.writestr(zipfile.ZipInfo(name, WHEEL_TIME), data, zipfile.ZIP_DEFLATED)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
            record.append(f"{name},sha256={digest.decode()},{len(data)}")
        record.append(f"{info}/RECORD,,")
        text = "\n".join(record) + "\n"
        z.writestr(zipfile.ZipInfo(f"{info}/RECORD", WHEEL_TIME), text, zipfile.ZIP_DEFLATED)
    return wheel


_REQUIREMENT = re.compile(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?")
_EXTRA = re.compile(r"""extra\s*==\s*["']([^"']+)["']""")


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(dist: importlib.metadata.Distribution) -> list[str]:
    """`name==version` of every installed distribution that `dist` needs, directly or
    through others: its requirements (not those of its extras), theirs (with the extras
    they ask for), and so on. A requirement that is not installed is left out (its marker
    does not hold here). The image gets the same versions (pip constraints)."""
    found: dict[str, str] = {}
    todo: list[tuple[importlib.metadata.Distribution, frozenset[str]]] = [(dist, frozenset())]
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:
        parent, extras = todo.pop()
        for line in parent.requires or ():
            requirement, _, marker = line.partition(";")
            wanted = {canonical(e) for e in _EXTRA.findall(marker)}
            if wanted and not wanted & extras:
                continue
            match = _REQUIREMENT.match(requirement)
            if match is None:
                continue
            name = canonical(match.group(1))
            extras_text = (match.group(2) or "").split(",")
            asked = frozenset(canonical(e.strip()) for e in extras_text if e.strip())
            if (name, asked) in seen:
                continue
            seen.add((name, asked))
            try:
                child = importlib.metadata.distribution(name)
            except importlib.metadata.PackageNotFoundError:
                continue
            found[name] = child.version
            todo.append((child, asked))
    found.pop(DIST, None)
    return sorted(f"{name}=={version}" for name, version in found.items())


# ------------------------------------------------------------------ docker


def quiet(argv: list[str]) -> bool:
    return subprocess.run(argv, capture_output=True).returncode == 0


def run(argv: list[str], **kwargs: Any) -> subprocess.CompletedProcess:
    """Run a command; DeployError with its output if it fails."""
    done = subprocess.run(argv, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        tail = "\n".join((done.stdout + done.stderr).splitlines()[-20:])
        raise DeployError(f"{' '.join(argv[:4])} ... failed ({done.returncode}):\n{tail}")
    return done


def image_exists(image: str) -> bool:
    return quiet(["docker", "image", "inspect", image])


def image_id(image: str) -> str:
    return run(["docker", "image", "inspect", "-f", "{{.Id}}", image]).stdout.strip()


def ensure_base(base: str) -> None:
    """The base image, made with docker/build-base.sh if it is the local default and
    missing; any other missing one is an error (deploy never pulls)."""
    if image_exists(base):
        return
    if base != LOCAL_BASE:
        raise DeployError(f"base image {base} is not local and deploy never pulls")
    print(f"deploy: building the base image {base} (debootstrap, ~1-4 min)")
    run(["bash", str(DOCKER_DIR / "build-base.sh"), base])


def check_python(base: str, version: tuple[int, int] | None = None) -> None:
    """The wheels are made for this Python; refuse before building when the base is the
    local default, whose Python (Debian bookworm's 3.11) would not install them."""
    version = version or (sys.version_info.major, sys.version_info.minor)
    if base == LOCAL_BASE and version != LOCAL_BASE_PYTHON:
        have, need = ".".join(map(str, version)), ".".join(map(str, LOCAL_BASE_PYTHON))
        raise DeployError(
            f"this is Python {have}, and the image's Python (in {base}) is {need}: the wheels "
            f"deploy makes here would not install there; run deploy with a Python {need}"
        )


def image_tag(installation: Installation, pinned: list[str], base_id: str) -> str:
    return f"{IMAGE_REPO}:src-{installation.fingerprint(*pinned, base_id)}"


def ensure_image(base: str) -> str:
    """The image of the installation that runs, on `base`; built if missing (never
    pulling), from wheels made in the cache folder."""
    ensure_base(base)
    installation = Installation.current()
    pinned = pins(installation.dist)
    image = image_tag(installation, pinned, image_id(base))
    if image_exists(image):
        return image
    check_python(base)
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="build-", dir=cache) as tmp:
        build = Path(tmp)
        context = build / "context"
        (context / "wheels").mkdir(parents=True)
        for name in RECIPE:
            shutil.copy2(DOCKER_DIR / name, context / name)
        kind = "checkout" if installation.checkout else "installed wheel"
        print(f"deploy: making a wheel of the {kind} at {installation.where}")
        project = installation.make_wheel(build / "project", build / "src")
        (build / "constraints.txt").write_text("".join(f"{p}\n" for p in pinned))
        dependency_wheels(project, context / "wheels", build / "constraints.txt", cache)
        print(f"deploy: building {image} on {base}")
        env = os.environ.copy()
        if not quiet(["docker", "buildx", "version"]):
            env["DOCKER_BUILDKIT"] = "0"  # no buildx here: the classic builder
        argv = ["docker", "build", "--pull=false", "--build-arg", f"BASE_IMAGE={base}"]
        argv += ["--label", f"{INSTALLATION_LABEL}={installation.where}"]
        run([*argv, "-t", image, "-f", str(context / "Dockerfile"), str(context)], env=env)
    remove_older_images(image, installation.where)
    return image


def dependency_wheels(project: Path, wheels: Path, constraints: Path, cache: Path) -> None:
    """The project's wheel and a wheel of every dependency, at the pinned versions, in
    `wheels`: from the cache's wheels/ if it has them all, else from the package index;
    new ones are kept in the cache's wheels/ for the next build."""
    store = cache / "wheels"
    store.mkdir(exist_ok=True)
    pip = [sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check"]
    pip += ["--wheel-dir", str(wheels), "--find-links", str(store), "-c", str(constraints)]
    if not quiet([*pip, "--no-index", str(project)]):
        print("deploy: fetching dependency wheels (pip wheel)")
        run([*pip, str(project)])
    for wheel in wheels.glob("*.whl"):
        if wheel.name != project.name and not (store / wheel.name).exists():
            partial = store / f".{wheel.name}.partial"
            shutil.copyfile(wheel, partial)
            partial.replace(store / wheel.name)  # atomic: a concurrent build sees all or none


def remove_older_images(image: str, where: Path) -> None:
    """Images built earlier from the same installation, unless a running deploy uses them."""
    label = f"label={INSTALLATION_LABEL}={where}"
    listed = run(
        ["docker", "image", "ls", "--filter", label, "--format", "{{.Repository}}:{{.Tag}}"]
    )
    for old in listed.stdout.split():
        if old != image and old.startswith(f"{IMAGE_REPO}:src-"):
            quiet(["docker", "image", "rm", old])
