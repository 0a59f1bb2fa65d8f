"""The documentation site: its pages' code runs as written, it builds strictly, and it renders.

Three checks:

* **The pages run.** Every page under ``docs/`` with runnable fenced blocks is one test. Its
  ``python`` blocks run in order in one Python process with one shared namespace (like a
  notebook); its ``bash`` blocks run with ``bash -euo pipefail``, in the same order. They run in a
  fresh temporary folder holding symlinks to the repository's ``cleanrl_scripts/``,
  ``benchmarks/`` and ``examples/``, with this interpreter's ``python`` and ``terl`` first on
  ``PATH``, ``MUJOCO_GL=egl``, ``MENAGERIE_ROOT`` passed on, a non-interactive matplotlib
  backend and one OpenMP thread (for speed on a shared machine; it changes no result). Blocks in
  any other language (``text``, ``console``, ``toml``, ...) are shown, not run. An HTML comment
  on the line right before a block adjusts it:

  - ``<!-- docs-test: skip -->``: the block is never run (``pip install``, a cluster address).
  - ``<!-- docs-test: replace "OLD" "NEW" ["OLD2" "NEW2" ...] -->``: text replacements applied
    before running, to shrink a realistic command to a seconds-long one. Every ``OLD`` must occur
    in the block, so a replacement that no longer matches fails instead of silently running the
    full-size command. ``\\"`` and ``\\\\`` escape a quote and a backslash inside the strings.

  One comment is about the whole page, on a line of its own anywhere outside a block:
  ``<!-- docs-test: requires NAME [NAME ...] -->`` names what the page's code needs that a machine
  may lack (``h1``: Menagerie's Unitree H1; ``sb3``, ``robotics``, ``ray``: optional extras). The
  page's test is marked ``requires(NAME, ...)``, which the root ``conftest.py`` skips, saying how
  to get what is missing.

* **The site builds** with ``mkdocs build --strict``: broken links, anchors and API references
  fail it.

* **The site renders** in headless Chromium (Debian's ``chromium`` and ``chromium-driver``),
  driven through chromedriver's W3C WebDriver HTTP interface with the standard library. The
  built site is served on 127.0.0.1; a tutorial page is screenshotted to PNG, every page with an
  image is checked for broken images, the equations of the concepts page must typeset, and no
  request may fail or leave the local server. Without Chromium this test is skipped, saying how
  to install it; under CI (``CI`` set, as CI services do, and as ``.ci/run`` does, which installs
  Chromium when missing) it fails instead. ``TERL_DOCS_SKIP_BROWSER=1`` skips it even there, for
  a machine that cannot have a browser. ``TERL_DOCS_SCREENSHOT_DIR=DIR`` keeps the screenshot.
"""

from __future__ import annotations

import base64
import functools
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
DOCS = REPO_ROOT / "docs"
RUNNABLE_LANGUAGES = ("python", "bash")
# Folders a page's code may use, linked into its temporary working folder.
LINKED_FOLDERS = ("cleanrl_scripts", "benchmarks", "examples")
# Stops a page that hangs, not a slow machine: tutorials/baselines.md took 190 s on its own on a
# 2-core machine shared with other jobs (load 11), longer beside the suite's second worker.
PAGE_TIMEOUT_S = 900

DIRECTIVE_LINE = re.compile(r"^\s*<!--\s*docs-test:(?P<body>.*?)-->\s*$")
OPENING_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")
QUOTED = re.compile(r'"((?:[^"\\]|\\.)*)"')


@dataclass(frozen=True)
class Block:
    """One fenced code block of a docs page, with its docs-test adjustments."""

    page: Path
    line: int
    """1-based line of the block's first line of code in the page."""
    language: str
    code: str
    skip: bool = False
    replacements: tuple[tuple[str, str], ...] = field(default=())

    @property
    def runnable(self) -> bool:
        return self.language in RUNNABLE_LANGUAGES and not self.skip

    def where(self) -> str:
        return f"{_display(self.page)}:{self.line}"

    def code_to_run(self) -> str:
        """The code with the replacements applied; raises if one no longer matches."""
        code = self.code
        for old, new in self.replacements:
            if old not in code:
                raise ValueError(f"{self.where()}: docs-test replace: {old!r} is not in the block")
            code = code.replace(old, new)
        return code


def _display(path: Path) -> str:
    try:
        return str(path.relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def _unescape(text: str) -> str:
    return re.sub(r"\\(.)", r"\1", text)


def parse_directive(body: str, where: str) -> tuple[bool, tuple[tuple[str, str], ...]]:
    """Parse the text of a block's ``<!-- docs-test: ... -->`` comment into (skip, replacements)."""
    body = body.strip()
    if body == "skip":
        return True, ()
    if body.startswith("replace"):
        arguments = body.removeprefix("replace")
        strings = [_unescape(s) for s in QUOTED.findall(arguments)]
        leftover = QUOTED.sub("", arguments).strip()
        if leftover or not strings or len(strings) % 2:
            raise ValueError(
                f'{where}: docs-test replace takes pairs of quoted strings "OLD" "NEW", '
                f"got {body!r}"
            )
        pairs = tuple(zip(strings[::2], strings[1::2], strict=True))
        if any(not old for old, _ in pairs):
            raise ValueError(f"{where}: docs-test replace: an empty OLD string")
        return False, pairs
    raise ValueError(f'{where}: unknown docs-test comment {body!r} (skip, replace "OLD" "NEW")')


def parse_blocks(text: str, page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page, in order, with their docs-test comments."""
    return parse_page(text, page)[0]


def parse_page(text: str, page: Path) -> tuple[list[Block], tuple[str, ...]]:
    """A Markdown page's fenced code blocks, in order, with their docs-test comments, and what
    its ``<!-- docs-test: requires ... -->`` comments name."""
    lines = text.splitlines()
    blocks: list[Block] = []
    requirements: list[str] = []
    pending: tuple[int, str] | None = None  # (line number, body) of a block's docs-test comment
    index = 0
    while index < len(lines):
        line = lines[index]
        directive = DIRECTIVE_LINE.match(line)
        if directive:
            if pending is not None:
                raise ValueError(f"{_display(page)}:{pending[0]}: two docs-test comments in a row")
            body = directive.group("body").strip()
            words = body.split()
            if words[:1] == ["requires"]:  # about the page, not the next block
                if len(words) == 1:
                    raise ValueError(f"{_display(page)}:{index + 1}: docs-test requires no name")
                requirements.extend(words[1:])
            else:
                pending = (index + 1, body)
            index += 1
            continue
        opening = OPENING_FENCE.match(line)
        if opening is None:
            if pending is not None:
                raise ValueError(
                    f"{_display(page)}:{pending[0]}: a docs-test comment must be on the line "
                    "right before a fenced block"
                )
            index += 1
            continue
        indent, fence = opening.group("indent"), opening.group("fence")
        info = opening.group("info").strip()
        language = info.split()[0].strip("{}").lstrip(".").lower() if info else ""
        closing = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
        end = index + 1
        while end < len(lines) and not closing.match(lines[end]):
            end += 1
        if end == len(lines):
            raise ValueError(f"{_display(page)}:{index + 1}: fenced block is never closed")
        body = [
            raw[len(indent) :] if raw.startswith(indent) else raw.lstrip()
            for raw in lines[index + 1 : end]
        ]
        skip, replacements = (False, ())
        if pending is not None:
            skip, replacements = parse_directive(pending[1], f"{_display(page)}:{pending[0]}")
            pending = None
        blocks.append(Block(page, index + 2, language, "\n".join(body) + "\n", skip, replacements))
        index = end + 1
    if pending is not None:
        raise ValueError(f"{_display(page)}:{pending[0]}: docs-test comment before no block")
    return blocks, tuple(requirements)


def runnable_pages() -> list[Path]:
    """Every page under docs/ with at least one block that runs, or with a malformed comment
    (whose test then fails with the parser's message instead of breaking the collection)."""
    pages = []
    for page in sorted(DOCS.rglob("*.md")):
        try:
            blocks = parse_blocks(page.read_text("utf-8"), page)
        except ValueError:
            pages.append(page)
            continue
        if any(block.runnable for block in blocks):
            pages.append(page)
    return pages


# Runs one page's blocks in order; python blocks share one namespace. A python block is compiled
# with the page as its file name, padded so that tracebacks give the line in the page.
PAGE_RUNNER = r"""
import json, subprocess, sys, traceback

namespace = {"__name__": "__main__"}
for block in json.loads(open(sys.argv[1], encoding="utf-8").read()):
    print(f"--- {block['where']} ({block['language']})", flush=True)
    if block["language"] == "python":
        try:
            code = compile("\n" * (block["line"] - 1) + block["code"], block["page"], "exec")
            exec(code, namespace)
        except BaseException:
            traceback.print_exc()
            print(f"FAILED: the python block at {block['where']}", flush=True)
            sys.exit(1)
        sys.stdout.flush()
        sys.stderr.flush()
    else:
        done = subprocess.run(["bash", "-euo", "pipefail", "-c", block["code"]])
        if done.returncode != 0:
            print(f"FAILED: the bash block at {block['where']}: exit {done.returncode}", flush=True)
            sys.exit(1)
"""


def page_environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.setdefault("MUJOCO_GL", "egl")
    env["MPLBACKEND"] = "Agg"
    env["OMP_NUM_THREADS"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_parse_blocks_reads_languages_comments_and_indented_fences(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    text = "\n".join(
        [
            "# A page",
            "<!-- docs-test: skip -->",
            "```bash",
            "pip install something",
            "```",
            "",
            "1. A list item:",
            "",
            '    <!-- docs-test: replace "--steps 1000" "--steps 5" "say \\"hi\\"" "x" -->',
            '    ```python title="run.py"',
            "    run('--steps 1000')",
            "    print('say \"hi\"')",
            "    ```",
            "",
            "~~~~text",
            "```python",
            "not a block of its own",
            "~~~~",
        ]
    )
    blocks = parse_blocks(text, page)
    assert [(b.language, b.line, b.skip, b.runnable) for b in blocks] == [
        ("bash", 4, True, False),
        ("python", 11, False, True),
        ("text", 16, False, False),
    ]
    assert blocks[1].code == "run('--steps 1000')\nprint('say \"hi\"')\n"
    assert blocks[1].code_to_run() == "run('--steps 5')\nprint('x')\n"
    assert blocks[2].code == "```python\nnot a block of its own\n"


def test_parse_blocks_rejects_stale_and_malformed_comments(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    stale = '<!-- docs-test: replace "--total-timesteps 9" "--total-timesteps 1" -->\n'
    (block,) = parse_blocks(stale + "```bash\npython train.py --steps 9\n```\n", page)
    with pytest.raises(ValueError, match="is not in the block"):
        block.code_to_run()
    malformed = [
        '<!-- docs-test: replace "only-old" -->\n```bash\nx\n```\n',
        "<!-- docs-test: skipp -->\n```bash\nx\n```\n",
        "<!-- docs-test: skip -->\n\n```bash\nx\n```\n",
        "```bash\nnever closed\n",
    ]
    for text in malformed:
        with pytest.raises(ValueError):
            parse_blocks(text, page)


def test_requires_comments_name_what_the_page_needs(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    text = "# H1\n<!-- docs-test: requires h1 -->\n\n<!-- docs-test: requires sb3 ray -->\n"
    blocks, requirements = parse_page(text + "<!-- docs-test: skip -->\n```bash\nx\n```\n", page)
    assert requirements == ("h1", "sb3", "ray")
    assert [(block.line, block.skip) for block in blocks] == [(7, True)]
    for malformed in (
        "<!-- docs-test: requires -->\n",
        "<!-- docs-test: skip -->\n<!-- docs-test: requires h1 -->\n```bash\nx\n```\n",
    ):
        with pytest.raises(ValueError):
            parse_page(malformed, page)


def test_pages_that_need_the_h1_are_marked() -> None:
    marks = {case.id: [mark.args for mark in case.marks] for case in page_cases()}
    assert marks["tutorials/h1_walk.md"] == marks["analysis.md"] == [("h1",)]
    assert marks["getting_started.md"] == []


def test_every_runnable_page_is_found() -> None:
    """The discovery the page tests rely on finds the tutorials (and so any page added later)."""
    found = {page.relative_to(DOCS).as_posix() for page in runnable_pages()}
    assert {"getting_started.md", "tutorials/wrap_an_env.md", "tutorials/h1_walk.md"} <= found


def page_cases() -> list[Any]:
    """The runnable pages as test parameters, each marked with what its code requires."""
    cases = []
    for page in runnable_pages():
        try:
            requirements = parse_page(page.read_text("utf-8"), page)[1]
        except ValueError:
            requirements = ()  # the test fails with the parser's message
        marks = [pytest.mark.requires(*requirements)] if requirements else []
        cases.append(pytest.param(page, marks=marks, id=page.relative_to(DOCS).as_posix()))
    return cases


@pytest.mark.parametrize("page", page_cases())
def test_page_runs_as_written(page: Path, tmp_path: Path) -> None:
    blocks = [b for b in parse_blocks(page.read_text("utf-8"), page) if b.runnable]
    for folder in LINKED_FOLDERS:
        (tmp_path / folder).symlink_to(REPO_ROOT / folder, target_is_directory=True)
    program = [
        {
            "page": str(page),
            "where": block.where(),
            "line": block.line,
            "language": block.language,
            "code": block.code_to_run(),
        }
        for block in blocks
    ]
    (tmp_path / ".docs_blocks.json").write_text(json.dumps(program), encoding="utf-8")
    (tmp_path / ".docs_runner.py").write_text(PAGE_RUNNER, encoding="utf-8")
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, ".docs_runner.py", ".docs_blocks.json"],
        cwd=tmp_path,
        env=page_environment(),
        capture_output=True,
        text=True,
        timeout=PAGE_TIMEOUT_S,
    )
    elapsed = time.perf_counter() - started
    output = (done.stdout + done.stderr)[-6000:]
    assert done.returncode == 0, f"{_display(page)} failed after {elapsed:.0f} s:\n{output}"
    print(f"{_display(page)}: {len(blocks)} blocks in {elapsed:.1f} s")


# ---------------------------------------------------------------- the site: build and render


@pytest.fixture(scope="module")
def built_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    site = tmp_path_factory.mktemp("site")
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=REPO_ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=PAGE_TIMEOUT_S,
    )
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stdout}\n{done.stderr}"
    return site


def test_site_builds_strict_with_every_section(built_site: Path) -> None:
    expected = [
        "index.html",
        "getting_started.html",
        "concepts.html",
        "tutorials/train_sac_terl.html",
        "reference/wrappers.html",
        "results/benchmarks/index.html",
        "results/benchmarks/sac_speed.html",
        "search/search_index.json",
        "assets/mathjax/tex-mml-chtml.js",
    ]
    for name in expected:
        assert (built_site / name).is_file(), f"{name} is not in the built site"
    # Every report in benchmarks/results is published, none copied by hand into docs/.
    for report in (REPO_ROOT / "benchmarks" / "results").glob("*.md"):
        assert (built_site / "results" / "benchmarks" / f"{report.stem}.html").is_file()
    # The API reference is rendered from the docstrings.
    wrappers = (built_site / "reference" / "wrappers.html").read_text("utf-8")
    assert "TrajectoryEntropyWrapper" in wrappers and "doc-function" in wrappers
    # Every local image of every page exists in the site.
    for html in built_site.rglob("*.html"):
        for source in re.findall(r'<img[^>]*\ssrc="([^"]+)"', html.read_text("utf-8")):
            if not source.startswith(("http:", "https:", "data:")):
                target = (html.parent / source.split("#")[0].split("?")[0]).resolve()
                assert target.is_file(), f"{html.relative_to(built_site)}: broken image {source}"


def test_every_public_name_has_a_docstring() -> None:
    """What the API reference shows: each exported name, and the public members of its classes."""
    import griffe

    package = griffe.load("terl_wrappers", search_paths=[str(REPO_ROOT)], resolve_aliases=True)
    missing = []
    for module_path in (
        "terl_wrappers",
        "terl_wrappers.wrappers",
        "terl_wrappers.envs",
        "terl_wrappers.analysis",
        "terl_wrappers.rl",
        "terl_wrappers.experiments",
        "terl_wrappers.integrations.sb3",
    ):
        module = package if module_path == "terl_wrappers" else package[module_path[14:]]
        for name in sorted(module.exports or ()):
            if name.startswith("__"):
                continue
            member = module[name]
            target = member.final_target if member.is_alias else member
            if not _documented(target):
                missing.append(f"{module_path}.{name}")
            if target.is_class:
                attributes = _attributes_section(target)
                for member_name, member in target.members.items():
                    if member_name.startswith("_") or member_name in attributes:
                        continue
                    if member.is_alias or _documented(member):
                        continue
                    missing.append(f"{module_path}.{name}.{member_name}")
    assert not missing, "public names without a docstring:\n" + "\n".join(missing)


def _documented(obj: Any) -> bool:
    return obj.docstring is not None and bool(obj.docstring.value.strip())


def _attributes_section(cls: Any) -> set[str]:
    if cls.docstring is None:
        return set()
    names = set()
    for section in cls.docstring.parse("google"):
        if section.kind.value == "attributes":
            names.update(attribute.name for attribute in section.value)
    return names


class _RecordingHandler(SimpleHTTPRequestHandler):
    """Serves the site and records every request's path and status."""

    requests: list[tuple[str, int]]

    def log_request(self, code: int | str = "-", size: int | str = "-") -> None:
        self.requests.append((self.path, int(code) if str(code).isdigit() else 0))

    def log_message(self, format: str, *args: Any) -> None:
        """Quiet: the test reads the recorded requests instead."""


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class WebDriver:
    """A minimal W3C WebDriver client for chromedriver, on urllib."""

    def __init__(self, url: str, session: str) -> None:
        self.url, self.session = url, session

    @staticmethod
    def call(url: str, method: str = "GET", payload: Any = None, timeout: float = 60) -> Any:
        data = None if payload is None else json.dumps(payload).encode()
        request = urllib.request.Request(
            url, data=data, method=method, headers={"Content-Type": "application/json"}
        )
        try:
            with urllib.request.urlopen(request, timeout=timeout) as response:
                return json.loads(response.read())["value"]
        except urllib.error.HTTPError as error:
            raise AssertionError(f"WebDriver {method} {url}: {error.read().decode()}") from None

    def command(self, method: str, path: str, payload: Any = None) -> Any:
        return self.call(f"{self.url}/session/{self.session}/{path}", method, payload)

    def open(self, url: str) -> None:
        self.command("POST", "url", {"url": url})

    def script(self, source: str, asynchronous: bool = False) -> Any:
        kind = "async" if asynchronous else "sync"
        return self.command("POST", f"execute/{kind}", {"script": source, "args": []})


def find_chromium() -> tuple[str, str]:
    """The paths of ``chromium`` and ``chromedriver``; skips the render check without them, or
    fails it under CI, which must not lose the check silently."""
    if os.environ.get("TERL_DOCS_SKIP_BROWSER") == "1":
        pytest.skip("TERL_DOCS_SKIP_BROWSER=1")
    chromium = shutil.which("chromium")
    chromedriver = shutil.which("chromedriver")
    if chromium is None or chromedriver is None:
        needs = (
            "the render check needs Debian's Chromium and chromedriver, not found on PATH: "
            "apt-get install chromium chromium-driver (.ci/run does it)"
        )
        if os.environ.get("CI", "").lower() not in ("", "0", "false"):
            pytest.fail(f"{needs}, or set TERL_DOCS_SKIP_BROWSER=1 to skip it under CI")
        pytest.skip(needs)
    return chromium, chromedriver


def test_a_missing_browser_skips_the_render_check_but_fails_it_under_ci(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # no chromium there
    monkeypatch.delenv("TERL_DOCS_SKIP_BROWSER", raising=False)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="apt-get install chromium chromium-driver"):
        find_chromium()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="TERL_DOCS_SKIP_BROWSER=1"):
        find_chromium()
    monkeypatch.setenv("TERL_DOCS_SKIP_BROWSER", "1")
    with pytest.raises(pytest.skip.Exception, match="TERL_DOCS_SKIP_BROWSER=1"):
        find_chromium()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    chromium, chromedriver = find_chromium()
    port = _free_port()
    profile = tmp_path_factory.mktemp("chromium-profile")
    driver_log = profile.parent / "chromedriver.log"
    with driver_log.open("w") as log:
        process = subprocess.Popen(
            [chromedriver, f"--port={port}"], stdout=log, stderr=subprocess.STDOUT
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                if WebDriver.call(f"{url}/status", timeout=5)["ready"]:
                    break
            except (urllib.error.URLError, ConnectionError):
                pass
            assert time.monotonic() < deadline, f"chromedriver did not start: {driver_log}"
            time.sleep(0.2)
        arguments = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            f"--user-data-dir={profile}",
            "--window-size=1280,1000",
        ]
        capabilities = {
            "capabilities": {
                "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": {"binary": chromium, "args": arguments},
                }
            }
        }
        session = WebDriver.call(f"{url}/session", "POST", capabilities, timeout=120)
        driver = WebDriver(url, session["sessionId"])
        try:
            yield driver
        finally:
            WebDriver.call(f"{url}/session/{driver.session}", "DELETE")
    finally:
        process.terminate()
        process.wait(timeout=30)


@pytest.fixture(scope="module")
def served_site(built_site: Path):
    handler = type("Handler", (_RecordingHandler,), {"requests": []})
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=built_site))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", handler.requests
    finally:
        server.shutdown()
        server.server_close()


BROKEN_IMAGES = """
return Array.from(document.images)
    .filter((image) => !image.complete || image.naturalWidth === 0)
    .map((image) => image.getAttribute("src"));
"""
FOREIGN_RESOURCES = """
return performance.getEntriesByType("resource").map((entry) => entry.name)
    .filter((name) => !name.startsWith(location.origin));
"""
TYPESET_MATH = """
const done = arguments[arguments.length - 1];
MathJax.startup.promise.then(() => done({
    equations: document.querySelectorAll("mjx-container").length,
    errors: document.querySelectorAll("mjx-merror").length,
    untypeset: document.querySelectorAll(".arithmatex:not(:has(mjx-container))").length,
}));
"""


# The browser comes first: without one, the test skips before it builds the site.
def test_site_renders_in_chromium(
    browser: WebDriver, built_site: Path, served_site: tuple[str, list[tuple[str, int]]]
) -> None:
    base, requests = served_site
    with_images = sorted(
        html.relative_to(built_site).as_posix()
        for html in built_site.rglob("*.html")
        if "<img" in html.read_text("utf-8")
    )
    pages = sorted({"index.html", "tutorials/train_sac_terl.html", *with_images})
    assert "getting_started.html" in pages and "results.html" in pages
    for page in pages:
        browser.open(f"{base}/{page}")
        assert browser.script('return document.querySelector("article h1") !== null'), page
        assert browser.script(BROKEN_IMAGES) == [], f"broken images on {page}"
        assert browser.script(FOREIGN_RESOURCES) == [], f"{page} loads from outside the site"

    browser.open(f"{base}/concepts.html")
    math = browser.script(TYPESET_MATH, asynchronous=True)
    assert math["equations"] >= 5 and math["errors"] == 0 and math["untypeset"] == 0, math

    browser.open(f"{base}/tutorials/train_sac_terl.html")
    screenshot = base64.b64decode(browser.command("GET", "screenshot"))
    folder = Path(os.environ.get("TERL_DOCS_SCREENSHOT_DIR") or built_site.parent)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "train_sac_terl.png").write_bytes(screenshot)
    pixels = iio.imread(folder / "train_sac_terl.png")
    assert pixels.ndim == 3 and pixels.shape[1] == 1280, pixels.shape
    # A rendered page has text, code and a coloured header: many colours, not a blank page.
    assert len(np.unique(pixels.reshape(-1, pixels.shape[-1]), axis=0)) > 50

    failed = [(request, status) for request, status in requests if status >= 400]
    assert not failed, f"requests the site could not serve: {failed}"
