"""`sm2p report` and the report page, from the tlogs of a real short flight (`sm2p fly`, which calls the
report at its end): what the figures show is checked against the tlog read independently (pymavlink,
the map's frame), the page is opened in headless Chromium. A foreign tlog is drawn as far as it goes
and says what it cannot draw."""
from __future__ import annotations

import base64
import json
import math
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from companion import mavlink as dialect
from test_sitl_support import world as load_test_world

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _read_all(path):
    log = dialect.connection(str(path))
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        out.append(m)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--out-dir", str(out), "--run-name", "f", "--quiet",
           "--guide", "straight", "--episodes", "24", "--particles", "300", "--max-steps", "10"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 3, proc.stderr            # the step limit: a failed mission
    line = json.loads(proc.stdout.strip().splitlines()[-1])
    return out, line


def _truth_and_reported(messages, w):
    truth, reported, seen = [], {}, set()
    for m in messages:
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src != (1, 1):
            continue
        if m.get_type() == "SIM_STATE":
            n, e = w.frame.to_local(m.lat_int * 1e-7, m.lon_int * 1e-7)
            truth.append((float(e), float(n), float(m.alt)))
        elif m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms // 5000 not in seen:
            seen.add(m.time_boot_ms // 5000)
            n, e = w.frame.to_local(m.lat * 1e-7, m.lon * 1e-7)
            reported[m.time_boot_ms // 5000] = (float(e), float(n), m.alt / 1000.0)
    return np.array(truth), reported


def _by_gid(fig, gid):
    found = [a for ax in fig.axes for a in ax.get_children() if a.get_gid() == gid]
    assert found, f"nothing drawn with gid {gid}"
    return found[0]


@pytest.mark.slow
def test_fly_leaves_the_flight_pictures_and_the_report(flight):
    out, line = flight
    for name in ("f_map.png", "f-flight.png", "f-timeline.png", "f-report.html"):
        assert (out / name).is_file() and (out / name).stat().st_size > 10_000, name
    assert line["report"] == str(out / "f-report.html")


@pytest.mark.slow
@pytest.mark.parametrize("which", ["f.tlog", "f-companion.tlog"])
def test_the_figures_show_what_the_tlog_holds(flight, tmp_path, which):
    from companion.report import make_report

    out, line = flight
    w = load_test_world("1")
    report = make_report(out / which, tmp_path, world=w)
    messages = _read_all(out / which)
    truth, reported = _truth_and_reported(messages, w)
    assert len(truth) >= 10                       # one SIM_STATE a step, and the end of the flight
    fig = report.figures["flight"]
    xy = _by_gid(fig, "track:truth").get_xydata()
    # The track drawn is the true track of the log: same points, same extent (to well under a metre).
    assert xy.shape == (len(truth), 2)
    np.testing.assert_allclose(xy, truth[:, :2], atol=0.05)
    assert np.allclose(xy.min(axis=0), truth[:, :2].min(axis=0), atol=0.05)
    assert np.allclose(xy.max(axis=0), truth[:, :2].max(axis=0), atol=0.05)
    rep = _by_gid(fig, "track:reported").get_xydata()
    np.testing.assert_allclose(rep, np.array([reported[k][:2] for k in sorted(reported)]), atol=0.05)
    # The advice: one dot a step, coloured by the advised action of that step.
    advice = {}
    for m in messages:
        if m.get_type() == "SM2P_ADVICE" and m.get_srcComponent() == 191:
            advice[m.step] = m
    assert sorted(advice) == list(range(10))
    dots = _by_gid(fig, "advice:actions")
    from companion.report.figures import ACTION_COLOURS
    from matplotlib.colors import to_rgba

    colours = dots.get_facecolors()
    assert len(colours) == 10
    for k, c in zip(sorted(advice), colours):
        assert tuple(c) == pytest.approx(to_rgba(ACTION_COLOURS[advice[k].suggested_action]))
    mean = _by_gid(fig, "belief:mean").get_xydata()
    n, e = w.frame.to_local([advice[k].mean_lat * 1e-7 for k in sorted(advice)],
                            [advice[k].mean_lon * 1e-7 for k in sorted(advice)])
    np.testing.assert_allclose(mean, np.column_stack([e, n]), atol=0.05)
    # The outcome and its cause, as the SITL wrote them.
    outcome = json.loads((out / "f.json").read_text())
    text = _by_gid(fig, "outcome").get_text()
    assert outcome["outcome"].upper() in text and outcome["cause"] in text and "step 10" in text
    # The timeline: altitude of the truth, the terrain below it, the advice strip, the fuel need.
    tl = report.figures["timeline"]
    alt = _by_gid(tl, "alt:truth").get_ydata()
    np.testing.assert_allclose(alt, truth[:, 2], atol=0.01)
    ground = _by_gid(tl, "alt:terrain_line").get_ydata()
    np.testing.assert_allclose(ground, w.terrain.surface(truth[:, 1], truth[:, 0]), atol=0.01)
    strips = [a for ax in tl.axes for a in ax.get_children() if str(a.get_gid()).startswith("strip:k")]
    assert len(strips) == 10
    need = _by_gid(tl, "fuel:need").get_ydata()
    assert np.all(np.isfinite(need)) and np.all(need > 0) and np.all(need < 100)
    ceiling = _by_gid(tl, "alt:ceiling").get_ydata()
    assert set(np.asarray(ceiling).tolist()) == {800.0}          # scenario 1's ceiling, never changed
    assert report.missing == []


def _page_is_self_contained(text: str) -> None:
    assert not re.search(r"(src|href)=\"(?!data:)", text), "the page refers to a file or the network"
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(imgs) == 2
    for b in imgs:
        assert base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_the_report_page_renders_in_chromium(flight, tmp_path):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium): the page is checked without a browser "
                    "in test_the_report_page_without_a_browser")
    out, _ = flight
    page = out / "f-report.html"
    text = page.read_text()
    _page_is_self_contained(text)
    # A copy that records, once loaded, what the browser made of the images (the page itself has no script).
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace("</body>", "<script>window.addEventListener('load', () => {"
                                  "document.body.setAttribute('data-images', Array.from(document.images)"
                                  ".map(i => i.complete + ':' + i.naturalWidth + 'x' + i.naturalHeight).join(' '));"
                                  "});</script></body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    dom = subprocess.run([CHROMIUM, *flags, f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000",
                          "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    images = re.search(r'data-images="([^"]*)"', dom.stdout)
    assert images, dom.stdout[:500]
    sizes = images.group(1).split()
    assert sizes == ["true:1200x1100", "true:1300x1100"], sizes       # both pictures decoded at full size
    outcome = json.loads((out / "f.json").read_text())
    shown = re.search(r'id="outcome"[^>]*>([^<]*)<', dom.stdout).group(1)
    assert outcome["outcome"].upper() in shown and outcome["cause"] in shown
    assert dom.stdout.count("<tr><td>") >= 10                     # the advice table, a row a step
    shot = tmp_path / "shot.png"
    proc = subprocess.run([CHROMIUM, *flags, f"--user-data-dir={tmp_path / 'profile2'}", "--window-size=1400,2400",
                           f"--screenshot={shot}", page.as_uri()], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    from matplotlib.image import imread

    pixels = imread(shot)
    assert pixels.shape[0] >= 2000 and pixels.std() > 0.05        # not a blank page


@pytest.mark.slow
def test_the_report_page_without_a_browser(flight):
    out, _ = flight
    text = (out / "f-report.html").read_text()
    _page_is_self_contained(text)
    outcome = json.loads((out / "f.json").read_text())
    assert f'{outcome["outcome"].upper()} - {outcome["cause"]} at step {outcome["steps"]}' in text
    assert "companion particles</th><td class=\"l\">300" in text


def _foreign_tlog(path, w, inside: bool = True):
    """An ArduPilot-like quadrotor's tlog: heartbeats and positions, nothing of SM2P."""
    from pymavlink import mavutil

    mav = mavutil.mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    mav.robust_parsing = True
    with open(path, "wb") as fh:
        for k in range(6):
            n, e = (-2000.0 + 300.0 * k, 1000.0) if inside else (0.0, 0.0)
            lat, lon = w.frame.to_geodetic(n, e) if inside else (-35.36, 149.16)
            t = int((time.time() + k) * 1e6)
            for msg in (mav.heartbeat_encode(2, 3, 0, 0, 4),
                        mav.global_position_int_encode(k * 5000, int(float(lat) * 1e7), int(float(lon) * 1e7),
                                                       300_000, 100_000, 0, 0, 0, 9000)):
                fh.write(t.to_bytes(8, "big") + msg.pack(mav))


def test_a_foreign_tlog_says_what_it_cannot_draw(tmp_path):
    w = load_test_world("1")
    path = tmp_path / "quad.tlog"
    _foreign_tlog(path, w, inside=False)
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "report", str(path), "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout)
    said = " | ".join(row["cannot_draw"])
    assert "no scenario could be told" in said and "not an SM2P flight" in said and "no SM2P_ADVICE" in said
    assert row["files"] == {"html": str(tmp_path / "r" / "quad-report.html")}
    page = (tmp_path / "r" / "quad-report.html").read_text()
    assert "not an SM2P flight" in page and "Outcome: unknown" in page


@pytest.mark.slow
def test_a_foreign_tlog_over_the_map_draws_its_reported_track(tmp_path):
    from companion.report import make_report

    w = load_test_world("1")
    path = tmp_path / "quad.tlog"
    _foreign_tlog(path, w, inside=True)
    report = make_report(path, tmp_path, world=w)
    assert report.scenario == "1"                                 # told from where the positions are
    xy = _by_gid(report.figures["flight"], "track:reported").get_xydata()
    np.testing.assert_allclose(xy[:, 1], -2000.0 + 300.0 * np.arange(6), atol=0.2)
    np.testing.assert_allclose(xy[:, 0], 1000.0, atol=0.2)
    said = " | ".join(report.missing)
    assert "no SIM_STATE" in said and "no SM2P_ADVICE" in said and "outcome is unknown" in said


def test_report_usage_errors_are_one_line(tmp_path):
    for args, needle in ((["report", str(tmp_path / "none.tlog")], "tlog not found"),):
        proc = subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"not a tlog at all, just text " * 10)
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "report", str(junk)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "no MAVLink packets" in proc.stderr, proc.stderr
