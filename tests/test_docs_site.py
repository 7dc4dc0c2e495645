"""The documentation site: its API pages cover the public API, their examples run, and
the built site renders in a real browser (headless Chromium).

The examples and the browser test are in the slow set (.ci/run runs them after it
built the site). The browser test builds the site with ``mkdocs build
--strict`` (which executes the notebooks, docs/hooks/notebooks.py) unless
``JAXCAVE_DOCS_SITE`` names a site already built that way (CI builds it once,
.ci/run), then opens the front page, a theory page and notebook pages in headless
Chromium and checks, in the page after its scripts ran, that every formula was
typeset by KaTeX, that no raw TeX delimiter is left in the text and that every image
loaded (``naturalWidth > 0``). Screenshots go to results/docs_site/.
"""

import ast
import functools
import http.server
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import threading

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"
PACKAGES = (
    "stress",
    "comminution",
    "flow",
    "coupled",
    "calibration",
    "planning",
    "runner",
    "io",
    "parallel",
    "data",
)


def _public_names(pkg: str) -> list[str]:
    """The names a subpackage's __init__.py re-exports (its public API)."""
    tree = ast.parse((ROOT / "jaxcave" / pkg / "__init__.py").read_text())
    names = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            names += [a.asname or a.name for a in node.names]
    return [n for n in names if not n.startswith("_")]


def test_api_pages_document_every_public_name():
    """Every re-exported name has a ``::: jaxcave.pkg.name`` block on an API page, and
    every block names something that exists (a new public name must be placed in a
    group, a removed one taken out)."""
    text = "\n".join(p.read_text() for p in sorted(API.glob("*.md")))
    documented = set(re.findall(r"^::: (jaxcave\.[\w.]+)\s*$", text, re.M))
    public = {f"jaxcave.{pkg}.{n}" for pkg in PACKAGES for n in _public_names(pkg)}
    assert public - documented == set(), "public names missing from docs/api/"
    assert documented - public == set(), "docs/api/ blocks that name nothing public"


def _examples():
    for page in sorted(API.glob("*.md")):
        m = re.search(r"## Example\n\n```python\n(.*?)\n```", page.read_text(), re.S)
        if m:
            yield pytest.param(m.group(1), id=page.stem)


@pytest.mark.slow  # a fresh interpreter and JAX compiles per page; CI runs it (.ci/run)
@pytest.mark.parametrize("code", list(_examples()))
def test_api_page_example_runs(code, tmp_path):
    """Each API page's example runs as printed, in a fresh interpreter, and prints."""
    script = tmp_path / "example.py"
    script.write_text(code)
    env = dict(os.environ, MPLBACKEND="Agg", JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip(), "the example printed nothing"


# -- the site in a browser ----------------------------------------------------------

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]

# Injected into each HTML page the test server sends (the site's files are not
# changed): after the page's own scripts ran, it records what the browser rendered
# in a <pre id="docs-check"> that --dump-dom then prints.
PROBE = """
<script>
window.addEventListener("load", function () {
  setTimeout(function () {
    // code, and the hidden copy-to-clipboard text of the notebook cells
    var skip = "pre, code, script, style, .katex, .katex-mathml, " +
      ".clipboard-copy-txt, #docs-check";
    var text = [];
    var walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
    while (walker.nextNode()) {
      var el = walker.currentNode.parentElement;
      if (el && !el.closest(skip)) text.push(walker.currentNode.nodeValue);
    }
    var imgs = Array.prototype.map.call(document.images, function (im) {
      return {src: im.currentSrc.slice(0, 80), complete: im.complete,
              naturalWidth: im.naturalWidth};
    });
    var raw = [].concat(
      Array.prototype.filter.call(document.querySelectorAll(".arithmatex"),
        function (el) { return !el.querySelector(".katex"); }
      ).map(function (el) { return el.textContent.slice(0, 80); }));
    var out = document.createElement("pre");
    out.id = "docs-check";
    out.style.display = "none";  // read by --dump-dom, kept out of the screenshots
    out.textContent = JSON.stringify({
      katex: document.querySelectorAll(".katex").length,
      katex_display: document.querySelectorAll(".katex-display").length,
      katex_errors: document.querySelectorAll(".katex-error").length,
      arithmatex: document.querySelectorAll(".arithmatex").length,
      untypeset: raw,
      text: text.join(" "),
      images: imgs,
      title: document.title
    });
    document.body.appendChild(out);
  }, 1500);
});
</script>
"""


class _Handler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # quiet
        pass

    def send_head(self):
        path = self.translate_path(self.path)
        if os.path.isdir(path):
            path = os.path.join(path, "index.html")
        if not path.endswith(".html") or not os.path.isfile(path):
            return super().send_head()
        body = (
            pathlib.Path(path)
            .read_bytes()
            .replace(b"</body>", PROBE.encode() + b"</body>", 1)
        )
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        import io

        return io.BytesIO(body)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A site built by ``mkdocs build --strict`` (or the one JAXCAVE_DOCS_SITE names),
    served on a free localhost port."""
    prebuilt = os.environ.get("JAXCAVE_DOCS_SITE")
    if prebuilt:
        site_dir = pathlib.Path(prebuilt)
        assert (site_dir / "index.html").is_file(), f"{site_dir}: no built site"
    else:
        site_dir = tmp_path_factory.mktemp("site")
        mkdocs = pathlib.Path(sys.executable).with_name("mkdocs")
        env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
        out = subprocess.run(
            [str(mkdocs), "build", "--strict", "--site-dir", str(site_dir)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=1800,
        )
        assert out.returncode == 0, out.stderr[-5000:]
    handler = functools.partial(_Handler, directory=str(site_dir))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


def _open(url: str, shot: pathlib.Path, profile: pathlib.Path) -> dict:
    """The probe's record of ``url`` after its scripts ran; a screenshot to ``shot``."""
    exe = _chromium()
    flags = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"]
    dom = subprocess.run(
        [*flags, "--virtual-time-budget=15000", "--dump-dom", url],
        capture_output=True,
        text=True,
        timeout=180,
    ).stdout
    m = re.search(r'<pre id="docs-check"[^>]*>(.*?)</pre>', dom, re.S)
    assert m, f"{url}: the page's scripts did not finish (no probe output)"
    import html

    record = json.loads(html.unescape(m.group(1)))
    subprocess.run(
        [
            *flags,
            "--virtual-time-budget=15000",
            "--window-size=1280,4000",
            f"--screenshot={shot}",
            url,
        ],
        capture_output=True,
        timeout=180,
    )
    assert shot.is_file() and shot.stat().st_size > 10_000, f"{shot}: no screenshot"
    return record


# page, at least this many typeset formulas, at least this many images
PAGES = [
    ("index", "", 1, 1),
    ("stress", "stress/", 20, 0),
    ("flow", "flow/", 8, 0),
    ("calibrate_by_gradients", "calibrate-by-gradients/", 5, 1),
    ("notebook_calibrate_stress", "notebooks/calibrate_stress/", 0, 2),
    ("notebook_your_mine", "notebooks/your_mine/", 0, 4),
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, path, min_math, min_images", PAGES, ids=[p[0] for p in PAGES]
)
def test_site_renders_in_chromium(site, tmp_path, name, path, min_math, min_images):
    if _chromium() is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    shots = ROOT / "results" / "docs_site"
    shots.mkdir(parents=True, exist_ok=True)
    rec = _open(f"{site}/{path}", shots / f"{name}.png", tmp_path / "profile")
    assert rec["katex"] >= min_math, rec["katex"]
    assert rec["katex_errors"] == 0
    assert rec["untypeset"] == [], "formulas KaTeX did not typeset"
    text = rec["text"]
    for raw in ("$$", "\\(", "\\)", "\\[", "\\]", "\\frac", "\\sum"):
        at = text.find(raw)
        context = " ".join(text[max(at - 80, 0) : at + 80].split())
        assert at < 0, f"raw TeX {raw!r} left in the page's text: ...{context}..."
    assert len(rec["images"]) >= min_images, rec["images"]
    for img in rec["images"]:
        assert img["complete"] and img["naturalWidth"] > 0, f"image did not load: {img}"
