"""Look at the built site in a real browser: headless Chromium renders pages, says whether their
figures loaded, their code blocks are there and fit the page, and takes a screenshot of each.

    sphinx-build -W -b html docs docs/_build/html
    python docs/check_pages.py                        # or: bash docs/check_pages.sh (builds first)

Needs Debian's ``chromium`` package (``apt-get install chromium``); nothing here downloads a
browser. The screenshots go to ``docs/_build/screenshots/``. Exit 1 when a page does not render,
has a figure that did not load, fewer figures, code blocks or links into the API reference than
it should, lacks the executed plot of a tutorial, or has a code block that scrolls sideways (a
line too long for the page at a 1280-pixel-wide window).
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: page -> what it must show: at least ``figures`` figures and ``code`` code blocks, at least
#: ``api_links`` links into the API reference, and (``plot``) a figure its tutorial drew when the
#: site was built. Every page is also checked for code blocks that scroll sideways.
PAGES = {
    "index.html": dict(figures=1, code=1, api_links=3),
    "install.html": dict(code=2),
    "tutorials/getting_started.html": dict(figures=1, code=8, api_links=5, plot=True),
    "api/generated/torchrl_defog.envs.FrameDropTransform.html": dict(code=1),
    "api/generated/torchrl_defog.drop.RandomRateDrop.html": dict(code=1),
    "guides/frame_dropping.html": dict(figures=2, code=4, api_links=3),
    "guides/torchrl_dt.html": dict(code=3, api_links=3),
    "guides/hydra.html": dict(code=3),
    "guides/remote.html": dict(figures=1, code=1, api_links=1),
    "guides/online.html": dict(figures=1, code=1, api_links=1),
    "examples.html": dict(code=5),
    "results.html": dict(figures=3, api_links=1),
    "cite.html": dict(code=2),
}
# The probe: loads a page in an iframe, waits for it and its images, and writes what it saw into
# its own DOM, which Chromium prints (--dump-dom). File pages share an origin only with
# --allow-file-access-from-files.
PROBE = r"""<!doctype html><html><body><iframe id="f" style="width:1280px;height:900px"></iframe>
<pre id="out">pending</pre><script>
const page = decodeURIComponent(location.hash.slice(1));
const f = document.getElementById('f');
f.onload = () => {
  const d = f.contentDocument;
  const imgs = [...d.querySelectorAll('article img, main img')];
  const wait = imgs.map(i => i.complete ? Promise.resolve() : new Promise(r => { i.onload = r; i.onerror = r; }));
  Promise.all(wait).then(() => {
    const pres = [...d.querySelectorAll('main div.highlight pre, article div.highlight pre')];
    const main = d.querySelector('main') || d.body;
    document.getElementById('out').textContent = JSON.stringify({
      title: d.title,
      images: imgs.length,
      broken: imgs.filter(i => !(i.naturalWidth > 0)).map(i => i.getAttribute('src')),
      // a figure a sphinx-gallery tutorial drew when it was executed at build time
      plots: imgs.filter(i => /sphx_glr_.*_\d{3}\.png/.test(i.getAttribute('src')) && i.naturalWidth > 0).length,
      code: new Set(pres).size,
      scrolling: pres.filter(p => p.scrollWidth > p.clientWidth + 1)
                     .map(p => p.textContent.split('\n').reduce((a, b) => (b.length > a.length ? b : a), '')
                                .slice(0, 60)),
      api_links: [...main.querySelectorAll('a[href]')]
                     .filter(a => /(^|\/)api\/generated\//.test(a.getAttribute('href'))).length,
      text: main.innerText.length,
    });
  });
};
f.src = page;
</script></body></html>"""


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("check_pages: no chromium on PATH (Debian: apt-get install chromium)")


def run_browser(args: list, timeout: float = 120.0) -> str:
    profile = tempfile.mkdtemp(prefix="chromium-")
    cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           f"--user-data-dir={profile}", "--allow-file-access-from-files", *args]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout).stdout
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def probe(site: Path, page: str) -> dict:
    probe_file = site / "_check_probe.html"
    probe_file.write_text(PROBE)
    dom = run_browser(["--virtual-time-budget=20000", "--dump-dom", f"{probe_file.as_uri()}#{page}"])
    m = re.search(r'<pre id="out">(.*?)</pre>', dom, re.S)
    if not m or m.group(1).strip() == "pending":
        return {"error": "the page did not finish loading in the browser"}
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--site", default=str(HERE / "_build" / "html"))
    p.add_argument("--shots", default=str(HERE / "_build" / "screenshots"))
    args = p.parse_args(argv)
    site, shots = Path(args.site).resolve(), Path(args.shots)
    if not (site / "index.html").is_file():
        sys.exit(f"check_pages: no built site at {site} (run: sphinx-build -W -b html docs {site})")
    shots.mkdir(parents=True, exist_ok=True)
    failed = []
    for page, want in PAGES.items():
        if not (site / page).is_file():
            failed.append(f"{page}: not built")
            continue
        seen = probe(site, page)
        shot = shots / (page.replace("/", "_").removesuffix(".html") + ".png")
        run_browser(["--window-size=1280,1600", f"--screenshot={shot}", (site / page).as_uri()])
        problems = []
        if "error" in seen:
            problems.append(seen["error"])
        else:
            if seen["broken"]:
                problems.append(f"figures that did not load: {seen['broken']}")
            if seen["images"] < want.get("figures", 0):
                problems.append(f"{seen['images']} figures, expected at least {want['figures']}")
            if want.get("plot") and not seen["plots"]:
                problems.append("no figure drawn by the tutorial's code (sphinx-gallery did not execute it?)")
            if seen["code"] < want.get("code", 0):
                problems.append(f"{seen['code']} code blocks, expected at least {want['code']}")
            if seen["api_links"] < want.get("api_links", 0):
                problems.append(f"{seen['api_links']} links into the API reference, expected at least "
                                f"{want['api_links']}")
            if seen["scrolling"]:
                problems.append(f"{len(seen['scrolling'])} code blocks scroll sideways, e.g. the line "
                                f"{seen['scrolling'][0]!r}...")
            if seen["text"] < 200:
                problems.append(f"only {seen['text']} characters of text")
        if not shot.is_file():
            problems.append("no screenshot")
        status = "ok" if not problems else "FAILED: " + "; ".join(problems)
        print(f"{page}: {seen.get('title', '?')!r}, {seen.get('images', 0)} figures, "
              f"{seen.get('code', 0)} code blocks, {seen.get('api_links', 0)} API links -> {shot} [{status}]")
        if problems:
            failed.append(page)
    (site / "_check_probe.html").unlink(missing_ok=True)
    if failed:
        print(f"check_pages: {len(failed)} of {len(PAGES)} pages failed: {', '.join(failed)}")
        return 1
    print(f"check_pages: {len(PAGES)} pages render with their figures, code blocks and API links; "
          "no code block scrolls sideways")
    return 0


if __name__ == "__main__":
    sys.exit(main())
