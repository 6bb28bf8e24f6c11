"""Look at the built site in a real browser: headless Chromium renders pages, says whether their
figures loaded and their code blocks are there, and takes a screenshot of each.

    sphinx-build -W -b html docs docs/_build/html
    python docs/check_pages.py                        # or: bash docs/check_pages.sh (builds first)

Needs Debian's ``chromium`` package (``apt-get install chromium``); nothing here downloads a
browser. The screenshots go to ``docs/_build/screenshots/``. Exit 1 when a page has a figure that
did not load, fewer figures or code blocks than it should, or does not render at all.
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

#: page -> (at least this many figures, at least this many code blocks)
PAGES = {
    "index.html": (1, 1),
    "api/generated/torchrl_defog.envs.FrameDropTransform.html": (0, 1),
    "api/generated/torchrl_defog.drop.RandomRateDrop.html": (0, 1),
    "guides/frame_dropping.html": (2, 3),
    "results.html": (3, 0),
}

# The probe: loads a page in an iframe, waits for it and its images, and writes what it saw into
# its own DOM, which Chromium prints (--dump-dom). File pages share an origin only with
# --allow-file-access-from-files.
PROBE = """<!doctype html><html><body><iframe id="f" style="width:1280px;height:900px"></iframe>
<pre id="out">pending</pre><script>
const page = decodeURIComponent(location.hash.slice(1));
const f = document.getElementById('f');
f.onload = () => {
  const d = f.contentDocument;
  const imgs = [...d.querySelectorAll('article img, main img')];
  const wait = imgs.map(i => i.complete ? Promise.resolve() : new Promise(r => { i.onload = r; i.onerror = r; }));
  Promise.all(wait).then(() => {
    document.getElementById('out').textContent = JSON.stringify({
      title: d.title,
      images: imgs.length,
      broken: imgs.filter(i => !(i.naturalWidth > 0)).map(i => i.getAttribute('src')),
      code: d.querySelectorAll('main div.highlight pre, article div.highlight pre').length,
      text: (d.querySelector('main') || d.body).innerText.length,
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
    for page, (min_images, min_code) in PAGES.items():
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
            if seen["images"] < min_images:
                problems.append(f"{seen['images']} figures, expected at least {min_images}")
            if seen["code"] < min_code:
                problems.append(f"{seen['code']} code blocks, expected at least {min_code}")
            if seen["text"] < 200:
                problems.append(f"only {seen['text']} characters of text")
        if not shot.is_file():
            problems.append("no screenshot")
        status = "ok" if not problems else "FAILED: " + "; ".join(problems)
        print(f"{page}: {seen.get('title', '?')!r}, {seen.get('images', 0)} figures, "
              f"{seen.get('code', 0)} code blocks -> {shot} [{status}]")
        if problems:
            failed.append(page)
    (site / "_check_probe.html").unlink(missing_ok=True)
    if failed:
        print(f"check_pages: {len(failed)} of {len(PAGES)} pages failed: {', '.join(failed)}")
        return 1
    print(f"check_pages: {len(PAGES)} pages render with their figures and code blocks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
