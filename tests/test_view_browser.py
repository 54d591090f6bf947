"""The ``view`` page in a real browser, used as a person would.

Drives the system's headless Chromium (Debian package ``chromium``; another executable
with ``M2J_CHROMIUM``) through playwright; no browser is downloaded.  Screenshots are
kept in ``$M2J_TEST_ARTIFACTS`` (default: the test's tmp_path).  Without Chromium or
playwright the test skips locally and FAILS under CI (``CI=true``).
"""

import base64
import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from view_fixtures import GHOST_FRAMES, PALM_GONE, SWAP_FRAMES, make_artefact_trial, make_robust_trial


def _need(problem: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"browser test cannot run in CI: {problem}")
    pytest.skip(problem)


def _chromium() -> str:
    exe = os.environ.get("M2J_CHROMIUM") or shutil.which("chromium") or shutil.which(
        "chromium-browser")
    if not exe:
        _need("no Chromium executable on PATH (apt-get install chromium, or set M2J_CHROMIUM)")
    return str(exe)


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory) -> Path:
    d = os.environ.get("M2J_TEST_ARTIFACTS")
    out = Path(d) if d else tmp_path_factory.mktemp("view_screenshots")
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture(scope="module")
def page_setup(tmp_path_factory):
    """The page of a trial with artefacts, open in headless Chromium."""
    try:
        import plotly  # noqa: F401
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        _need(f"{exc.name} is not installed (pip install '.[test]')")
    exe = _chromium()
    from mocap2joints.evaluation.view import build_view, page_payload, write_view_html

    d = tmp_path_factory.mktemp("view_page")
    trial = make_artefact_trial(d)
    view = build_view(trial["path"], trial["subject"])
    html = d / "view.html"
    write_view_html(view, html)
    log = {"console": [], "errors": [], "requests": [], "blocked": []}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=[
            "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.on("console", lambda m: log["console"].append((m.type, m.text)))
        page.on("pageerror", lambda e: log["errors"].append(str(e)))
        page.on("request", lambda r: log["requests"].append(r.url))

        def route(r):
            if r.request.url.startswith("file://"):
                r.continue_()
            else:  # a request that would leave the machine: recorded and refused
                log["blocked"].append(r.request.url)
                r.abort()

        page.route("**/*", route)
        page.goto(html.as_uri())
        page.wait_for_function("document.body.dataset.ready === '1' && "
                               "document.body.dataset.frame === '0'", timeout=60_000)
        page.wait_for_timeout(500)
        yield {"page": page, "view": view, "payload": page_payload(view), "log": log,
               "html": html, "browser": browser, "dir": d}
        browser.close()


def _png(b: bytes) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(io.BytesIO(b), format="png")[..., :3]


def _frame(page) -> int:
    return int(page.evaluate("document.body.dataset.frame"))


def _set_frame(page, k: int) -> None:
    """Move the slider to frame ``k`` (Home / End keys, or dragging it there)."""
    slider = page.get_by_role("slider", name="frame")
    last = int(slider.get_attribute("max"))
    if k in (0, last):
        slider.focus()
        page.keyboard.press("Home" if k == 0 else "End")
    else:
        slider.fill(str(k))  # sets the value and fires input, as a drag does
    page.wait_for_function(f"document.body.dataset.frame === '{k}'", timeout=20_000)
    page.wait_for_timeout(200)


def test_page_loads_offline_and_draws_the_hand(page_setup, artefacts):
    page, log = page_setup["page"], page_setup["log"]
    errors = [t for kind, t in log["console"] if kind == "error"]
    assert errors == [] and log["errors"] == []
    assert log["blocked"] == [] and all(u.startswith("file://") for u in log["requests"])
    assert len(log["requests"]) == 1  # the page itself: everything else is inline
    shot = page.locator("#m2j-3d").screenshot(path=str(artefacts / "view_frame0.png"))
    img = _png(shot)
    assert img.std() > 0.05  # not blank: a white canvas has std 0
    # the hand is there: green-to-red residual colours and the dark bones are drawn
    dark = (img.max(axis=2) < 0.45).mean()
    assert dark > 0.002, dark
    page.screenshot(path=str(artefacts / "view_page.png"))
    # the header states the trial, subject and units
    header = page.locator("#m2j-header").inner_text()
    assert "trial.trc" in header and "S1" in header and "mm" in header and "deg" in header
    assert page.locator("#m2j-facts dt", has_text="status").is_visible()
    assert page.locator("#m2j-facts dt", has_text="robust IK").is_visible()


def test_angle_panel_shows_every_dof(page_setup):
    page, view = page_setup["page"], page_setup["view"]
    panel = page.locator("#m2j-angles")
    for dof in view.dof_names:
        assert panel.get_by_text(dof, exact=True).is_visible(), dof
    # the flag strip: what was done to the samples, and when
    for label in ("flags", "spike", "filled", "missing", "rejected (robust IK)",
                  "swapped (repaired)", "at limit"):
        assert panel.get_by_text(label, exact=True).is_visible(), label
    n_spikes = page.evaluate("document.getElementById('m2j-angles').data"
                             ".find(t => t.name === 'removed spike').x.length")
    assert n_spikes == len(view.events["spike_t"]) >= 1
    # a band per run of not-converged frames (the lost palm is one)
    n_bands = len(page_setup["payload"]["bands"])
    assert n_bands >= 1
    assert panel.locator(".shapelayer path").count() == n_bands  # drawn below the traces


def test_slider_changes_the_drawn_frame(page_setup, artefacts):
    page, view = page_setup["page"], page_setup["view"]
    _set_frame(page, 0)
    before = page.locator("#m2j-3d").screenshot()
    x0 = page.evaluate("document.getElementById('m2j-3d').data[2].x")
    k = 40
    _set_frame(page, k)
    after = page.locator("#m2j-3d").screenshot(path=str(artefacts / f"view_frame{k}.png"))
    assert np.abs(_png(after) - _png(before)).mean() > 1e-3
    x1 = page.evaluate("document.getElementById('m2j-3d').data[2].x")
    assert x0 != x1
    # the current frame is marked in the angle panel, at its time on the time axis
    # (oracle: where plotly itself puts the axis' tick labels)
    cursor = page.locator("#m2j-cursor")
    assert cursor.is_visible()
    assert float(cursor.get_attribute("data-t")) == pytest.approx(view.time[k], abs=1e-5)
    ticks = {}
    for el in page.locator("#m2j-angles .xtick text").all():
        b = el.bounding_box()
        ticks[float(el.text_content())] = b["x"] + b["width"] / 2
    (t_a, x_a), (t_b, x_b) = sorted(ticks.items())[0], sorted(ticks.items())[-1]
    c = cursor.bounding_box()
    expected = x_a + (view.time[k] - t_a) / (t_b - t_a) * (x_b - x_a)
    assert abs(c["x"] + c["width"] / 2 - expected) < 2.0  # px
    assert f"frame {view.frames[k]}" in page.locator("#m2j-frame-label").inner_text()


def _drawn(page, trace):
    xyz = page.evaluate(f"(() => {{ const d = document.getElementById('m2j-3d').data[{trace}];"
                        " return [d.x, d.y, d.z]; })()")
    return np.array([[np.nan if v is None else v for v in c] for c in xyz], float).T


def test_drawn_markers_are_the_data_in_either_frame(page_setup):
    """What the page draws at a frame equals the view's arrays (palm, then lab frame)."""
    page, view, payload = page_setup["page"], page_setup["view"], page_setup["payload"]
    k = 30
    _set_frame(page, k)
    T = view.T_lab_palm[k]
    Rt, t = T[:3, :3].T, T[:3, 3]
    meas_palm = 1e3 * (view.measured[k] - t) @ Rt.T
    res = payload["measured"]["scale"] + 0.01  # int16 storage, float32 transforms
    missing = view.state[k] == 3
    got = _drawn(page, 2)
    assert np.nanmax(np.abs(got[~missing] - meas_palm[~missing])) < res
    assert np.isnan(got[missing]).all()
    assert np.nanmax(np.abs(_drawn(page, 1) - 1e3 * view.model_markers[k])) < res
    page.get_by_role("radio", name="lab frame S_MC").check()
    page.wait_for_function(
        "document.getElementById('m2j-3d').layout.scene.xaxis.title.text.includes('S_MC')")
    page.wait_for_timeout(500)
    centre = np.array(payload["lab_centre_mm"])
    got = _drawn(page, 2)
    assert np.nanmax(np.abs(got[~missing] - (1e3 * view.measured[k][~missing] - centre))) < res
    model_lab = 1e3 * (view.model_markers[k] @ T[:3, :3].T + t) - centre
    assert np.nanmax(np.abs(_drawn(page, 1) - model_lab)) < res + 0.01
    page.get_by_role("radio", name="palm frame S_H").check()
    page.wait_for_timeout(500)


def test_unregistered_palm_frame_draws_no_model(page_setup):
    page, view = page_setup["page"], page_setup["view"]
    k = int(np.flatnonzero((view.frames > PALM_GONE.start) & (view.frames < PALM_GONE.stop))[0])
    _set_frame(page, k)
    assert np.isnan(_drawn(page, 1)).all()  # no palm frame: nothing invented
    assert "not converged" in page.locator("#m2j-frame-label").inner_text()


def test_play_and_pause(page_setup):
    page = page_setup["page"]
    _set_frame(page, 0)
    page.get_by_role("button", name="Play", exact=True).click()
    page.wait_for_function("parseInt(document.body.dataset.frame) >= 5", timeout=20_000)
    page.get_by_role("button", name="Pause", exact=True).click()
    page.wait_for_timeout(300)
    stopped = _frame(page)
    assert stopped >= 5
    page.wait_for_timeout(700)
    assert _frame(page) == stopped
    assert int(page.get_by_role("slider", name="frame").input_value()) == stopped


def test_page_is_self_contained_bytes(page_setup):
    """The file embeds plotly.js and the data once (no per-frame copies)."""
    html = page_setup["html"].read_text()
    payload = page_setup["payload"]
    assert html.count(payload["measured"]["data"][:64]) == 1
    assert html.count("Plotly.newPlot") >= 1 and "cdn" not in html.split("<script>\n", 1)[0]
    assert base64.b64decode(payload["measured"]["data"])  # valid base64


def test_robust_flags_drawn_and_named(page_setup, artefacts):
    """A trial with a label swap and a ghost: both marked in 3D, in the legend and header."""
    from mocap2joints.evaluation.view import build_view, write_view_html

    d = page_setup["dir"] / "robust"
    d.mkdir()
    trial = make_robust_trial(d)
    view = build_view(trial["path"], trial["subject"])
    write_view_html(view, d / "robust.html")
    page = page_setup["browser"].new_page(viewport={"width": 1400, "height": 1000})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto((d / "robust.html").as_uri())
    page.wait_for_function("document.body.dataset.ready === '1' && "
                           "document.body.dataset.frame === '0'", timeout=60_000)
    legend = page.locator("#m2j-3d .legend")
    for name in ("rejected (robust IK, raw)", "swapped (repaired labels)"):
        assert legend.get_by_text(name, exact=True).is_visible(), name
    facts = page.locator("#m2j-facts").inner_text()
    assert "1 swaps repaired (I2 <-> I3)" in facts and "samples rejected" in facts
    assert f"status\n{view.info['status']}" in facts
    names = view.marker_names
    # a swapped frame: the two markers ringed where the IK used them (the data's own)
    k = int(np.flatnonzero((view.frames > SWAP_FRAMES.start + 5)
                           & (view.frames < SWAP_FRAMES.stop - 5))[0])
    _set_frame(page, k)
    ring = _drawn(page, 5)
    T = view.T_lab_palm[k]
    want = 1e3 * (view.measured[k][[names.index("I2"), names.index("I3")]] - T[:3, 3]) @ T[:3, :3]
    assert ring.shape == (2, 3) and np.abs(ring - want).max() < 0.1
    assert np.isnan(_drawn(page, 4)).all()  # no rejected sample in this frame
    page.locator("#m2j-3d").screenshot(path=str(artefacts / "view_swap.png"))
    # a ghost frame: one rejected sample, drawn apart (not in the measured trace)
    k = int(np.flatnonzero(view.frames == GHOST_FRAMES.start + 1)[0])
    _set_frame(page, k)
    assert _drawn(page, 4).shape == (1, 3) and np.isfinite(_drawn(page, 4)).all()
    assert np.isnan(_drawn(page, 2)[names.index("R3")]).all()
    page.screenshot(path=str(artefacts / "view_robust_page.png"))
    assert errors == []
    page.close()
