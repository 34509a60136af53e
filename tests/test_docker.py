"""docker/Dockerfile (no engine runs here): it parses, installs the README's apt
packages, runs ``gpubake serve`` as a non-root user, and leaves LP_NUM_THREADS
to the user."""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILE = ROOT / "docker" / "Dockerfile"
INSTRUCTIONS = {"FROM", "RUN", "CMD", "LABEL", "EXPOSE", "ENV", "ADD", "COPY", "ENTRYPOINT",
                "VOLUME", "USER", "WORKDIR", "ARG", "ONBUILD", "STOPSIGNAL", "HEALTHCHECK",
                "SHELL", "MAINTAINER"}


def parse(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with comments dropped and continuation lines joined."""
    out: list[tuple[str, str]] = []
    buf = ""
    for line in text.splitlines():
        s = line.strip()
        if not buf and (not s or s.startswith("#")):
            continue
        if buf and s.startswith("#"):
            continue
        if s.endswith("\\"):
            buf += s[:-1] + " "
            continue
        buf += s
        word, _, rest = buf.partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    assert not buf, "dangling line continuation"
    return out


def apt_packages(command: str) -> set[str]:
    pkgs: set[str] = set()
    for part in re.split(r"&&|;|\|\|", command):
        words = shlex.split(part)
        while words and words[0] in ("sudo", "$SUDO"):
            words = words[1:]
        if words[:2] in (["apt-get", "install"], ["apt", "install"]):
            pkgs |= {w for w in words[2:] if not w.startswith("-")}
    return pkgs


def readme_packages() -> set[str]:
    text = (ROOT / "README.md").read_text()
    lines = [ln for ln in text.splitlines() if "apt-get install" in ln]
    assert len(lines) == 1, lines  # one apt line in the set-up section
    return apt_packages(lines[0].strip())


def test_dockerfile_parses_and_installs_the_readme_packages():
    steps = parse(DOCKERFILE.read_text())
    assert steps and all(k in INSTRUCTIONS for k, _ in steps), [k for k, _ in steps]
    assert steps[0][0] == "FROM" and re.match(r"python:3\.(1[1-9])", steps[0][1])
    installed = set().union(*(apt_packages(a) for k, a in steps if k == "RUN"))
    want = readme_packages()
    assert want == {"libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libgles2", "libosmesa6"}
    assert installed == want
    runs = " ".join(a for k, a in steps if k == "RUN")
    assert "rm -rf /var/lib/apt/lists" in runs
    assert re.search(r"pip install [^&]*\[service\]", runs), "the service extra is installed"


def test_entrypoint_is_gpubake_serve_as_a_non_root_user():
    steps = parse(DOCKERFILE.read_text())
    kinds = [k for k, _ in steps]
    entry = [a for k, a in steps if k == "ENTRYPOINT"]
    assert len(entry) == 1 and json.loads(entry[0]) == ["gpubake", "serve"]
    users = [a for k, a in steps if k == "USER"]
    assert users and users[-1] not in ("root", "0")
    last_run = max(i for i, k in enumerate(kinds) if k == "RUN")
    assert kinds.index("USER") > max(i for i, (k, a) in enumerate(steps)
                                     if k == "RUN" and "apt-get" in a)
    assert max(i for i, k in enumerate(kinds) if k == "USER") > last_run
    env = " ".join(a for k, a in steps if k == "ENV")
    # reachable through a published port; the token is still required at start-up
    assert "GPUBAKE_HOST=0.0.0.0" in env and "GPUBAKE_TOKEN" not in env
    assert "--insecure-local" not in DOCKERFILE.read_text().split("ENTRYPOINT")[-1]


def test_lp_num_threads_is_honoured(tmp_path):
    """No value is baked into the image; the service only fills it in when unset."""
    steps = parse(DOCKERFILE.read_text())
    assert not [a for k, a in steps if k in ("ENV", "ARG") and "LP_NUM_THREADS" in a]
    from gpubake.service.config import ServiceConfig
    from gpubake.service.db import JobStore
    from gpubake.service.worker import WorkerPool, apply_lp_num_threads

    cfg = ServiceConfig(data_dir=tmp_path, workers=2)
    pool = WorkerPool(cfg, JobStore(cfg.db_path))
    assert pool._cfg_dict["_lp_num_threads"] == max(1, (os.cpu_count() or 1) // 2)
    env = {"LP_NUM_THREADS": "3"}
    apply_lp_num_threads(env, 8)
    assert env == {"LP_NUM_THREADS": "3"}
    env = {}
    apply_lp_num_threads(env, 8)
    assert env == {"LP_NUM_THREADS": "8"}
