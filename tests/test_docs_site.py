"""The docs site (mkdocs.yml, cc_rl/docs_site.py): ``mkdocs build --strict`` succeeds, the generated env
and scenario pages exist with their tables, and the leaderboard page, opened in headless Chromium,
shows tables with rows and images that loaded."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.slow

# Opens the leaderboard in an iframe (same origin under --allow-file-access-from-files) and writes what
# rendered into #out: the body rows of each table and, per image, whether it decoded (naturalWidth > 0).
# The probe image that does not exist must come out broken: the check can tell a missing image.
PROBE = """<!doctype html><html><body><pre id="out">pending</pre>
<img id="probe" src="no-such-image.gif">
<iframe id="f" src="leaderboard/index.html" width="1200" height="900"></iframe>
<script>
document.getElementById("f").addEventListener("load", function () {
  var d = this.contentDocument, p = document.getElementById("probe");
  document.getElementById("out").textContent = JSON.stringify({
    title: d.title,
    tables: Array.from(d.querySelectorAll("article table")).map(function (t) { return t.querySelectorAll("tbody tr").length; }),
    images: Array.from(d.querySelectorAll("article img")).map(function (i) {
      return {src: i.getAttribute("src"), complete: i.complete, width: i.naturalWidth};
    }),
    probe: {complete: p.complete, width: p.naturalWidth}
  });
});
</script></body></html>
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("mkdocs", reason="the docs extra is not installed: pip install -c constraints.txt -e '.[docs]'")
    pytest.importorskip("mkdocstrings", reason="the docs extra is not installed: pip install -c constraints.txt -e '.[docs]'")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def _scenarios() -> list:
    return sorted(p.stem for p in (ROOT / "configs" / "scenarios").glob("*.yaml"))


def test_every_env_id_has_its_page_with_the_code_s_tables(site: Path) -> None:
    import cc_rl
    from cc_rl.envs import multi_segment_arm, tendon_arm_avoid

    one = (cc_rl.ENV_ID, cc_rl.RESIDUAL_ENV_ID, cc_rl.GOAL_ENV_ID, cc_rl.GOAL_RESIDUAL_ENV_ID)
    for env_id in one + tuple(cc_rl.MULTI_SEGMENT_ENTRY_POINTS):
        html = (site / "envs" / env_id.split("/")[-1] / "index.html").read_text()
        assert env_id in html and html.count("<table>") >= 7, env_id  # spaces, the docstring's tables, the knobs
        default_config = tendon_arm_avoid.default_config if env_id in one else multi_segment_arm.default_config
        for section, fields in default_config().items():
            for field in fields if isinstance(fields, dict) else [section]:
                assert (f"{section}.{field}" if isinstance(fields, dict) else field) in html, (env_id, section, field)
    direct = (site / "envs" / "TendonArmAvoid-v1" / "index.html").read_text()
    for heading in ("Action Space", "Observation Space", "Rewards", "Episode End", "Info", "Configuration knobs"):
        assert f">{heading}<" in direct, heading
    assert "tip_reading_valid" in direct and "ever_collided" in direct  # rows of the observation and info tables


def test_every_scenario_file_has_its_page_with_a_clip_and_its_parameters(site: Path) -> None:
    assert _scenarios()
    for name in _scenarios():
        html = (site / "scenarios" / name / "index.html").read_text()
        assert "<table>" in html and "obstacles.radius_m" in html, name
        assert f'src="../{name}.gif"' in html, name
        gif = (site / "scenarios" / f"{name}.gif").read_bytes()
        assert gif[:6] in (b"GIF87a", b"GIF89a") and len(gif) > 5000, name


def test_the_leaderboard_renders_its_tables_and_images_in_headless_chromium(site: Path, tmp_path: Path) -> None:
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    agg = json.loads((ROOT / "baselines" / "results" / "aggregate.json").read_text())
    (site / "probe.html").write_text(PROBE)
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run"]
    cmd += ["--disable-background-networking", "--disable-component-update", "--disable-sync", "--allow-file-access-from-files"]
    cmd += [f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=20000", "--dump-dom", (site / "probe.html").as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="out">([^<]*)</pre>', proc.stdout)
    assert m, (proc.stdout[-2000:], proc.stderr[-2000:])
    seen = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert "Leaderboard" in seen["title"]
    assert seen["tables"] == [len(agg["results"])] * len(agg["meta"]["scenarios"])  # one row per policy, per scenario
    assert seen["probe"]["width"] == 0  # a missing image reads as missing
    srcs = {i["src"] for i in seen["images"]}
    assert {f"../scenarios/{s}.gif" for s in agg["meta"]["scenarios"]} <= srcs
    assert all(i["complete"] and i["width"] > 0 for i in seen["images"]), seen["images"]
