"""The docs mirror the code and link to what exists, the map names every module, the README stays a front door,
every package and script is mypy --strict clean, every script starts."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.name for p in (ROOT / "ros_ws" / "src").iterdir() if (p / p.name / "__init__.py").is_file())


def test_interfaces_generated_sections_are_up_to_date() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_docs.py"), "--check"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_interfaces_topic_table_lists_every_topic() -> None:
    from fleet_ros.topics import TOPIC_TABLE

    text = (ROOT / "docs" / "interfaces.md").read_text(encoding="utf-8")
    for t in TOPIC_TABLE:
        assert f"| `{t.name}` | `{t.type}` |" in text


def test_readme_is_a_front_door_of_at_most_300_lines() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; the details belong in docs/"


DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "benchmarks").glob("*.md")),
             *sorted((ROOT / "ros_ws" / "src").glob("*/README.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize("doc", DOC_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_at_an_existing_file(doc: Path) -> None:
    """Every relative Markdown link of the README, docs/*.md and the package READMEs names a file or folder of
    the repository (an anchor after '#' is not checked; web and mail links are not followed)."""
    text = re.sub(r"```.*?```", "", doc.read_text(encoding="utf-8"), flags=re.S)
    missing = []
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if not (doc.parent / path).exists():
            missing.append(target)
    assert not missing, f"{doc.relative_to(ROOT)} links to missing files: {missing}"


def test_docs_exist_and_the_readme_links_every_page() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    assert pages, "docs/ holds no pages"
    for name in pages:
        assert f"(docs/{name})" in readme, f"README.md does not link docs/{name}"


def test_the_workspace_is_mypy_strict_clean() -> None:
    """Every package of the workspace, the user's commands, the benchmarks and the developer tools pass
    ``mypy --strict`` (mypy.ini), in one run: a new package is checked without being named here."""
    pytest.importorskip("mypy")
    packages = [str(ROOT / "ros_ws" / "src" / p / p) for p in PACKAGES]
    files = sorted(str(p) for folder in ("scripts", "benchmarks", "tools") for p in (ROOT / folder).glob("*.py"))
    proc = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "mypy.ini"), *packages, *files],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_every_package_is_on_mypys_path() -> None:
    """mypy reads each package from this tree (mypy_path), not the copy bootstrap.sh installed into .venv."""
    config = (ROOT / "mypy.ini").read_text(encoding="utf-8")
    path = re.search(r"^mypy_path = (.*)$", config, re.M)
    assert path is not None, "mypy.ini has no mypy_path"
    listed = {entry.rsplit("/", 1)[-1] for entry in path[1].split(":")}
    assert listed == set(PACKAGES), (f"mypy.ini mypy_path: missing {sorted(set(PACKAGES) - listed)}, "
                                     f"gone {sorted(listed - set(PACKAGES))}")


ENTRY_POINTS = sorted(f"{d}/{p.name}" for d in ("scripts", "benchmarks", "tools") for p in (ROOT / d).glob("*.py")
                      if p.name not in ("_paths.py", "benchlib.py"))


@pytest.mark.parametrize("script", ENTRY_POINTS)
def test_every_script_starts_and_prints_its_usage(script: str) -> None:
    """Each entry point, benchmark and tool imports what it needs and answers --help (a renamed helper breaks
    a benchmark at once)."""
    out = subprocess.run([sys.executable, str(ROOT / script), "--help"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, f"{script} --help: exit {out.returncode}\n{out.stderr[-2000:]}"
    assert "usage" in out.stdout.lower(), f"{script} --help printed no usage:\n{out.stdout[:500]}"


def test_scripts_hold_only_entry_points() -> None:
    """scripts/ keeps the user's commands, each a thin wrapper of a package's main (the logic lives in ros_ws)."""
    for path in (ROOT / "scripts").glob("*.py"):
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
        assert len(lines) <= 25, f"{path.name}: {len(lines)} lines; its logic belongs in a package"


@pytest.mark.parametrize("package", sorted(p.name for p in (ROOT / "ros_ws" / "src").iterdir()
                                           if (p / "README.md").is_file()))
def test_every_package_readme_lists_exactly_its_modules(package: str) -> None:
    """A package README's module table names every module of the package and no module that is gone."""
    src = ROOT / "ros_ws" / "src" / package
    modules = {p.name for p in (src / package).glob("*.py") if p.name != "__init__.py"}
    listed = set(re.findall(r"^\| `([\w.]+\.py)` \|", (src / "README.md").read_text(encoding="utf-8"), re.M))
    assert listed == modules, f"{package}/README.md: missing {sorted(modules - listed)}, gone {sorted(listed - modules)}"


def _architecture_map() -> dict[str, dict[str, str]]:
    """The module tree of docs/architecture.md: package -> {module: its one-line job}. A package line is
    ``  <package>/  ...`` (two spaces), a module line under it ``    <module>.py  <job>`` (four)."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    tree: dict[str, dict[str, str]] = {}
    package: str | None = None
    for line in text.splitlines():
        if m := re.match(r"^  (\w+)/(?:\s|$)", line):
            package = m[1]
            tree.setdefault(package, {})
        elif (m := re.match(r"^    (\w+\.py)(?:\s+(.*))?$", line)) and package is not None:
            tree[package][m[1]] = (m[2] or "").strip()
        elif line.strip() and not line.startswith("  "):
            package = None
    return tree


def test_the_architecture_map_lists_every_module_with_its_job() -> None:
    """docs/architecture.md names every package of the workspace and, under it, every module with its job, and
    nothing that is gone (the map the others read stays true as modules come and go)."""
    tree = _architecture_map()
    packages = sorted(p.name for p in (ROOT / "ros_ws" / "src").iterdir() if (p / p.name / "__init__.py").is_file())
    problems = [f"package {p}/ has no line `  {p}/  <what it is>`" for p in packages if p not in tree]
    problems += [f"`  {p}/` names no package of ros_ws/src" for p in sorted(set(tree) - set(packages))]
    for package in packages:
        modules = {f.name for f in (ROOT / "ros_ws" / "src" / package / package).glob("*.py") if f.name != "__init__.py"}
        listed = tree.get(package, {})
        problems += [f"add `    {m}  <its job>` under `  {package}/`" for m in sorted(modules - set(listed))]
        problems += [f"{package}/{m} is gone: remove its line" for m in sorted(set(listed) - modules)]
        problems += [f"{package}/{m} has no job after its name" for m, job in sorted(listed.items()) if not job]
    assert not problems, "docs/architecture.md, module tree:\n  " + "\n  ".join(problems)


#: Everything that names the workspace's modules: the docs, and the sources (docstrings, comments, imports).
NAMING_FILES = [*DOC_FILES, *sorted((ROOT / "ros_ws" / "src").glob("*/*/*.py")),
                *sorted((ROOT / "ros_ws" / "src").glob("*/launch/*.py")),
                *(p for d in ("scripts", "benchmarks", "tools", "tests") for p in sorted((ROOT / d).glob("*.py"))),
                *(p for d in ("scenarios", "studies") for p in sorted((ROOT / d).glob("*.yaml")))]


def test_every_dotted_module_name_exists() -> None:
    """A ``package.module`` that the docs or the sources name (``fleet_bringup.capacity``) is a module of the
    package, or a name its ``__init__`` exports (``fleet_bag.open_bag``): no map names a room that is gone."""
    gone = set()
    for doc in NAMING_FILES:
        gone |= {f"{doc.relative_to(ROOT)}: {name}" for name in _gone_modules(doc.read_text(encoding="utf-8"))}
    assert not gone, "names of modules that do not exist:\n  " + "\n  ".join(sorted(gone))


def _gone_modules(text: str) -> set[str]:
    gone = set()
    for package, name in re.findall(r"\b(" + "|".join(PACKAGES) + r")\.(\w+)", text):
        base = ROOT / "ros_ws" / "src" / package / package
        if (base / f"{name}.py").is_file() or (base / name).is_dir() or name in ("py", "launch", "yaml"):
            continue
        if not re.search(rf"\b{name}\b", (base / "__init__.py").read_text(encoding="utf-8")):
            gone.add(f"{package}.{name}")
    return gone
