"""The product's two installs on a fresh machine, each into a new virtual environment without the test extras:

- the README's first command, ``bash scripts/install.sh && .venv/bin/ccong serve``, on a copy of the checkout
  (its tracked and untracked-but-not-ignored files, as a fresh clone holds);
- the Dockerfile's, replayed without a Docker engine: only the paths its ``COPY`` lines name, its
  ``pip install`` lines run as written (in a venv standing in for the image's Python), then its ``CMD``.

The rest of the suite runs in the dev environment, where the extras bring modules the plain install may lack
(httpx once: every test passed while the start command stopped with ModuleNotFoundError). Each install creates
an agency, starts the service and runs a small analysis to its end.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from ccong_testkit.service import REPO, SHORT_OPTIONS, SHORT_STEPS, Proc, free_port, poll_analysis, wait_for

pytestmark = [pytest.mark.service, pytest.mark.timeout(900)]


def _copy_checkout(dest: Path) -> None:
    """What a fresh clone holds (plus files not yet committed, so the test checks the work at hand)."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                            capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        source = REPO / rel
        if source.is_file():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def _plain_env() -> dict[str, str]:
    """The environment of a new user's shell: none of this session's ccong settings, virtual env or paths."""
    drop = ("CCONG_", "VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not p.startswith(str(Path(sys.prefix))))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _missing_module(text: str) -> str:
    found = re.search(r"No module named '([^']+)'", text)
    return (f"the plain install lacks the module '{found.group(1)}': declare its package in [project].dependencies "
            "of pyproject.toml\n") if found else ""


def _dockerfile() -> tuple[list[tuple[str, str]], list[str], list[str]]:
    """The Dockerfile's (source, destination) COPY pairs, its ``pip install`` commands, and its CMD."""
    copies: list[tuple[str, str]] = []
    installs: list[str] = []
    cmd: list[str] = []
    for line in (REPO / "Dockerfile").read_text().splitlines():
        word, _, rest = line.strip().partition(" ")
        if word == "COPY":
            *sources, dest = shlex.split(rest)
            copies += [(source, dest) for source in sources]
        elif word == "RUN" and "pip install" in rest:
            installs += [part.strip() for part in rest.split("&&") if "pip install" in part]
        elif word == "CMD":
            cmd = json.loads(rest)
    return copies, installs, cmd


def _install_as_the_readme(src: Path, env: dict[str, str]) -> Path:
    _copy_checkout(src)
    assert (src / "scripts" / "install.sh").is_file() and not (src / ".venv").exists()
    base_python = getattr(sys, "_base_executable", sys.executable)
    installed = subprocess.run(["bash", "scripts/install.sh"], cwd=src, env={**env, "PYTHON": base_python},
                               capture_output=True, text=True, timeout=800)
    assert installed.returncode == 0, f"scripts/install.sh failed:\n{installed.stdout}\n{installed.stderr}"
    return src / ".venv" / "bin"


def _install_as_the_image(app: Path, env: dict[str, str]) -> Path:
    """The image's /app: what its COPY lines bring (a glob as Docker reads it: ``README.md*`` may match
    nothing), installed by its own pip lines."""
    copies, installs, _ = _dockerfile()
    assert installs, "the Dockerfile has no `pip install` line"
    checkout = app.parent / "checkout"
    _copy_checkout(checkout)
    app.mkdir()
    for source, dest in copies:
        matches = sorted(checkout.glob(source)) if any(c in source for c in "*?[") else [checkout / source]
        for found in matches:
            into_dir = dest.endswith("/") or dest == "."
            if found.is_dir():  # Docker copies a directory's contents to the destination
                shutil.copytree(found, app / dest, dirs_exist_ok=True)
            else:
                target = app / dest / found.name if into_dir else app / dest
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(found, target)
    base_python = getattr(sys, "_base_executable", sys.executable)
    image_python = app.parent / "image-python"
    subprocess.run([base_python, "-m", "venv", str(image_python)], check=True, timeout=300)
    bin_dir = image_python / "bin"
    for command in installs:
        words = shlex.split(command)
        assert words[:2] == ["pip", "install"], command
        done = subprocess.run([str(bin_dir / "python"), "-m", *words, "-q"], cwd=app, env=env, capture_output=True,
                              text=True, timeout=800)
        assert done.returncode == 0, f"the Dockerfile's `{command}` failed:\n{done.stdout}\n{done.stderr}"
    return bin_dir


@pytest.mark.parametrize("recipe", ["readme", "dockerfile"])
def test_a_fresh_install_serves_an_analysis(tmp_path: Path, recipe: str) -> None:
    env = _plain_env()
    if recipe == "readme":
        bin_dir = _install_as_the_readme(tmp_path / "ccong", env)
        serve = [str(bin_dir / "ccong"), "serve"]
    else:
        bin_dir = _install_as_the_image(tmp_path / "app", env)
        _, _, cmd = _dockerfile()
        assert cmd[:2] == ["ccong", "serve"], f"the image's CMD is {cmd}"
        serve = [str(bin_dir / "ccong"), "serve"]  # its --host 0.0.0.0 --port 8000 become a free port on 127.0.0.1
    ccong = bin_dir / "ccong"
    dev_tool = subprocess.run([str(bin_dir / "python"), "-c", "import pytest"], capture_output=True)
    assert dev_tool.returncode != 0, "the plain install has the test extras: this test would check nothing"

    work = tmp_path / "work"  # `ccong serve` writes its SQLite database in its working directory
    work.mkdir()
    made = subprocess.run([str(ccong), "agency", "create", "fresh-install"], cwd=work, env=env,
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, _missing_module(made.stderr) + made.stderr
    key = made.stdout.strip()
    assert key.startswith("ccg_") and "\n" not in key, made.stdout

    port = free_port()
    server = Proc([*serve, "--host", "127.0.0.1", "--port", str(port), "--require-keys"], env,
                  tmp_path / "serve.log", work)
    base = f"http://127.0.0.1:{port}"

    def up() -> bool:
        if not server.alive:
            log = server.log()
            raise AssertionError(f"ccong serve exited ({server.p.returncode}):\n{_missing_module(log)}{log}")
        try:
            return httpx.get(base + "/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_for(up, 180, "the freshly installed `ccong serve` to answer /healthz")
        auth = {"Authorization": f"Bearer {key}"}
        with httpx.Client(base_url=base, timeout=30, headers=auth) as http:
            r = http.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "peak_demand_veh_h": 5500,
                                                    "steps": SHORT_STEPS, "options": SHORT_OPTIONS})
            assert r.status_code == 202, r.text
            analysis = poll_analysis(http, r.json()["url"], timeout_s=300)
            assert analysis["status"] == "succeeded", f"{analysis}\n{_missing_module(server.log())}{server.log()}"
            assert 0.0 <= analysis["result"]["controllable_congestion"] <= 1.0
            assert http.get("/").status_code == 200  # the dashboard ships with the install
    finally:
        server.stop()
