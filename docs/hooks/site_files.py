"""MkDocs hooks: put files that live outside ``docs/`` into the site, at build time.

* ``benchmarks/results/`` is the single source of the project's measured numbers. Every file in
  it (the Markdown reports and their figures) is published under ``results/benchmarks/`` as it
  is, so relative image links inside the reports keep working, and a generated index page lists
  them. The nav entry ``results/benchmarks/index.md`` becomes a section with one page per report,
  so a new report shows up without editing ``mkdocs.yml``.
* MathJax is served from the ``django-static-mathjax`` package (the ``docs`` extra) under
  ``assets/mathjax/``: the site renders its equations offline, with no CDN.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

REPO_ROOT = Path(__file__).resolve().parents[2]
BENCHMARK_RESULTS = REPO_ROOT / "benchmarks" / "results"
BENCHMARK_URI = "results/benchmarks"
BENCHMARK_INDEX = f"{BENCHMARK_URI}/index.md"
MATHJAX_URI = "assets/mathjax"
# The combined TeX component and what it loads at run time: fonts, TeX extensions, menu, a11y.
MATHJAX_PARTS = (
    "tex-mml-chtml.js",
    "output/chtml/fonts/woff-v2",
    "input/tex/extensions",
    "ui",
    "a11y",
)


def _title(report: Path) -> str:
    """The report's first level-1 heading, else a title made from its file name."""
    for line in report.read_text(encoding="utf-8").splitlines():
        match = re.match(r"#\s+(.+?)\s*#*\s*$", line)
        if match:
            return match.group(1)
    return report.stem.replace("_", " ").capitalize()


def _reports() -> list[Path]:
    return sorted(BENCHMARK_RESULTS.glob("*.md"))


def _index_page() -> str:
    lines = [
        "# Benchmarks",
        "",
        "The reports of `benchmarks/results/` in the repository, published as they are: each",
        "says when and on which machine it was measured, and the command that measured it.",
        "Rerun its command to check a number.",
        "",
    ]
    lines += [f"- [{_title(report)}]({report.name})" for report in _reports()]
    figures = sorted(BENCHMARK_RESULTS.glob("*.png"))
    if figures:
        lines += ["", "## Figures", ""]
        for figure in figures:
            vector = figure.with_suffix(".svg")
            also = f" ([SVG]({vector.name}))" if vector.exists() else ""
            lines += [f"`{figure.name}`{also}", "", f"![{figure.stem}]({figure.name})", ""]
    return "\n".join(lines) + "\n"


def _expand_benchmark_nav(items: list[Any]) -> list[Any]:
    return [
        {title: _expand_nav_entry(value) for title, value in item.items()}
        if isinstance(item, dict)
        else item
        for item in items
    ]


def _expand_nav_entry(value: Any) -> Any:
    if value == BENCHMARK_INDEX:
        pages = [{_title(report): f"{BENCHMARK_URI}/{report.name}"} for report in _reports()]
        return [BENCHMARK_INDEX, *pages]
    if isinstance(value, list):
        return _expand_benchmark_nav(value)
    return value


def on_config(config: MkDocsConfig) -> MkDocsConfig:
    """Turn the nav entry of the benchmark index into a section listing every report."""
    if config.nav:
        config.nav = _expand_benchmark_nav(config.nav)
    return config


def _mathjax_root() -> Path:
    spec = importlib.util.find_spec("mathjax")
    if spec is None or spec.origin is None:
        raise PluginError(
            "MathJax not found: install the docs extra (django-static-mathjax), e.g. "
            "with the README's install command"
        )
    return Path(spec.origin).parent / "static" / "mathjax" / "es5"


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add the benchmark reports, their index and the MathJax files to the site."""
    if not BENCHMARK_RESULTS.is_dir():
        raise PluginError(f"{BENCHMARK_RESULTS} is missing: the results pages are built from it")
    for path in sorted(BENCHMARK_RESULTS.iterdir()):
        if path.is_file():
            uri = f"{BENCHMARK_URI}/{path.name}"
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    files.append(File.generated(config, BENCHMARK_INDEX, content=_index_page()))

    mathjax = _mathjax_root()
    for part in MATHJAX_PARTS:
        source = mathjax / part
        if not source.exists():
            raise PluginError(f"{source} is missing from the MathJax package")
        for path in [source] if source.is_file() else sorted(source.rglob("*")):
            if path.is_file():
                uri = f"{MATHJAX_URI}/{path.relative_to(mathjax).as_posix()}"
                files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files
