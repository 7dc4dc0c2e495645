"""mkdocs hook: every notebook of notebooks/ becomes an executed page of the site.

The notebooks are committed without outputs (tests/test_notebooks.py checks that and
runs each one). At build time this hook executes each notebook once into
docs/notebooks/ (not committed), with the inline matplotlib backend so the figures
are part of the page, and mkdocs-jupyter renders those copies (it never executes).

A copy is reused while its key matches: the SHA-256 of the notebook and of every file
of the jaxcave package, so a change to either re-executes it, and an unchanged tree
(``mkdocs serve``, a second build) costs nothing. The nav's entries under
``notebooks/`` are fitted to the notebooks present: an entry whose notebook is absent
is dropped, and a notebook that is not listed is appended to the "Notebooks" section.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]
SOURCES = ROOT / "notebooks"
COPIES = ROOT / "docs" / "notebooks"
MARK = "jaxcave_docs"  # metadata key of a copy this hook wrote
INLINE = "module://matplotlib_inline.backend_inline"

log = logging.getLogger("mkdocs.hooks.notebooks")


def _package_digest() -> str:
    h = hashlib.sha256()
    for p in sorted((ROOT / "jaxcave").rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".so":
            h.update(str(p.relative_to(ROOT)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def cache_key(source: pathlib.Path, package_digest: str | None = None) -> str:
    """The key of an executed copy of ``source``: notebook and package contents."""
    h = hashlib.sha256(source.read_bytes())
    h.update((package_digest or _package_digest()).encode())
    return h.hexdigest()


def _is_ours(copy: pathlib.Path) -> dict | None:
    """The mark of a copy this hook wrote, or None (not a file, not ours)."""
    if copy.is_symlink() or not copy.is_file():
        return None
    try:
        meta = json.loads(copy.read_text()).get("metadata", {})
    except (OSError, ValueError):
        return None
    mark = meta.get(MARK)
    return mark if isinstance(mark, dict) else None


def execute(source: pathlib.Path, key: str) -> None:
    """Run ``source`` top to bottom in a fresh kernel; write the executed copy."""
    import nbclient
    import nbformat

    nb = nbformat.read(source, as_version=4)
    # the kernel inherits the environment: CI sets MPLBACKEND=Agg, which would keep
    # the figures out of the outputs; the inline backend renders them headless
    saved = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = INLINE
    try:
        nbclient.NotebookClient(
            nb,
            timeout=600,
            kernel_name="python3",
            resources={"metadata": {"path": str(ROOT)}},
        ).execute()
    finally:
        if saved is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = saved
    nb.metadata[MARK] = {"key": key, "source": f"notebooks/{source.name}"}
    COPIES.mkdir(exist_ok=True)
    copy = COPIES / source.name
    if copy.exists() and _is_ours(copy) is None:
        raise RuntimeError(f"{copy}: exists and was not written by this hook")
    tmp = copy.with_suffix(".ipynb.tmp")
    nbformat.write(nb, tmp)
    tmp.replace(copy)


def refresh() -> list[str]:
    """Execute every notebook whose copy is missing or stale; return the names."""
    digest = _package_digest()
    present = sorted(SOURCES.glob("*.ipynb"))
    for source in present:
        key = cache_key(source, digest)
        mark = _is_ours(COPIES / source.name)
        if mark is not None and mark.get("key") == key:
            continue
        log.info("executing notebooks/%s for the site", source.name)
        execute(source, key)
    # copies of notebooks that are gone (only the ones this hook wrote)
    if COPIES.is_dir():
        names = {s.name for s in present}
        for copy in COPIES.glob("*.ipynb"):
            if copy.name not in names and _is_ours(copy) is not None:
                copy.unlink()
    return [s.name for s in present]


def _fit_nav(nav: list, names: set[str]) -> set[str]:
    """Drop notebook entries that are absent; return the names that were listed."""
    listed: set[str] = set()
    for i in range(len(nav) - 1, -1, -1):
        item = nav[i]
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            listed |= _fit_nav(value, names)
        elif isinstance(value, str) and value.startswith("notebooks/"):
            name = value.removeprefix("notebooks/")
            if name in names:
                listed.add(name)
            else:
                del nav[i]
    return listed


def on_config(config):
    names = refresh()
    nav = config.get("nav")
    if nav is None:
        return config
    listed = _fit_nav(nav, set(names))
    extra = [f"notebooks/{n}" for n in names if n not in listed]
    if extra:
        for item in nav:
            if isinstance(item, dict) and "Notebooks" in item:
                item["Notebooks"].extend(extra)
                break
        else:
            nav.append({"Notebooks": extra})
    return config
