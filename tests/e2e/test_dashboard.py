"""The browser dashboard, driven by Playwright in Debian's Chromium against ``vbi serve`` started here.

- ``test_set_up_and_result_in_the_browser``: sign in with the bootstrap key, upload a synthetic clip
  (progress bar), place the spec's bridge and reference points by clicking at their pixels (pixel →
  screen through the shown image's scale), draw the two wheel boxes by dragging on a later frame
  (vehicle mode ``track``), ask for the KLT comparison, submit; wait for success; every chart has its
  traces (plotly graph divs' ``data``), the downloads answer; no console errors. Screenshots of the set-up
  and result pages (1280×800 and a 390×844 phone) go to ``test-artifacts/``.
- ``test_spectrogram_has_a_ridge``: the same with a time-frequency analysis in the spec (skipped, naming
  what is missing, while the pipeline rejects ``tfa``).
- ``test_a_spec_error_is_shown_next_to_its_field``, ``test_sign_out``,
  ``test_another_organisation_sees_nothing``.

Skipped with the reason when ``/usr/bin/chromium`` or the ``playwright`` package is missing.
"""

from __future__ import annotations

import csv
import json
import re
import secrets
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e import harness as h

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
CLIP = {"width": 640, "height": 360, "fps": 30.0, "duration_s": 2.0, "seed": 1}
WHEEL_FRAME = 30  # both wheels are in the picture from about frame 20 of this clip
DESKTOP = {"width": 1280, "height": 800}
PHONE = {"width": 390, "height": 844}
JOB_TIMEOUT_MS = 180_000

try:
    from playwright.sync_api import Browser, Page, sync_playwright
except ImportError:  # the dev extra is not installed
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="the playwright package is not installed (dev extra)"),
    pytest.mark.skipif(
        not CHROMIUM.is_file(), reason=f"{CHROMIUM} is missing: apt-get install chromium (.ci/run does)"
    ),
]


# --- the stack and the browser -------------------------------------------------------------------------


@dataclass
class Served:
    url: str
    key: str
    root: Path
    proc: h.Proc

    def env(self) -> dict[str, str]:
        return h.clean_env(VBI_DATA_DIR=str(self.root / "vbi-data"))

    def new_key(self, org: str) -> str:
        """A key of another organisation, from ``vbi keys create`` on the same data dir."""
        import subprocess

        proc = subprocess.run(
            [*h.VBI, "keys", "create", "--org", org],
            env=self.env(),
            cwd=self.root,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``vbi serve`` (embedded Valkey, worker, API, SQLite) on a free port, with a bootstrap key."""
    root = tmp_path_factory.mktemp("dashboard")
    key = "e2e-dash-" + secrets.token_hex(16)
    port = h.free_port()
    proc = h.Proc(
        "serve",
        [*h.VBI, "serve", "--host", "127.0.0.1", "--port", str(port)],
        h.clean_env(VBI_DATA_DIR=str(root / "vbi-data"), VBI_BOOTSTRAP_API_KEY=key),
        root / "serve.log",
        cwd=root,
    )
    url = f"http://127.0.0.1:{port}"

    def ready() -> bool:
        if not proc.alive():
            raise AssertionError(f"vbi serve exited during start\n{proc.tail(80)}")
        try:
            up = httpx.get(f"{url}/readyz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False
        return up and bool(re.search(r"@\S+ ready\.", proc.text()))

    try:
        h.wait_for(ready, 90, "vbi serve's API (/readyz) and worker to be ready", lambda: proc.tail(80))
        yield Served(url, key, root, proc)
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@dataclass
class Tab:
    """A page in a fresh browser context (its own cookies), with what its console said."""

    page: Page
    console: list[str] = field(default_factory=list)
    job_polls: list[int] = field(default_factory=list)  # statuses of GET /api/v1/jobs/{id}

    def errors(self, allowed: tuple[str, ...] = ()) -> list[str]:
        return [m for m in self.console if not any(re.search(a, m) for a in allowed)]


def new_tab(browser: Browser, viewport: dict[str, int] = DESKTOP) -> Tab:
    context = browser.new_context(viewport=viewport, accept_downloads=True)
    page = context.new_page()
    page.set_default_timeout(30_000)
    tab = Tab(page)

    def on_console(msg: Any) -> None:
        if msg.type == "error":
            tab.console.append(f"{msg.text} @ {msg.location.get('url', '')}")

    def on_response(r: Any) -> None:
        if r.request.method == "GET" and re.search(r"/api/v1/jobs/[0-9a-f]{32}$", r.url):
            tab.job_polls.append(r.status)

    page.on("console", on_console)
    page.on("pageerror", lambda err: tab.console.append(f"uncaught: {err}"))
    page.on("response", on_response)
    return tab


@pytest.fixture
def tab(browser: Browser) -> Iterator[Tab]:
    t = new_tab(browser)
    try:
        yield t
    finally:
        t.page.context.close()


# the result page asks for the annotated video (issue 6, point 6) and shows it when it answers 200;
# until the worker makes it, that request answers 404, which Chromium logs as a console error
NO_ANNOTATED_VIDEO_YET = (r"status of 404 .*@ http://[^ ]+/api/v1/jobs/[0-9a-f]{32}/annotated\.mp4$",)


# --- the clip and its spec ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Clip:
    path: Path
    spec: dict[str, Any]
    wheels: list[dict[str, Any]]  # the truth's wheel boxes in WHEEL_FRAME


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    from pipeline import synth

    d = tmp_path_factory.mktemp("dashboard_clip")
    synth.render(synth.scenario_config("handheld", **CLIP), d)
    spec = json.loads((d / "spec.json").read_text())
    with open(d / "truth.csv") as f:
        row = list(csv.DictReader(f))[WHEEL_FRAME]
    wheels = [{"id": w, "box_px": [float(row[f"{w}_box_{k}_px"]) for k in "xywh"]} for w in ("rear", "front")]
    return Clip(d / "clip.mp4", spec, wheels)


def tfa_missing(clip: Clip) -> str | None:
    """Why the pipeline cannot run a time-frequency analysis yet, or None when it can: a spec with ``tfa``
    is checked by ``pipeline.analysis.analyze`` before any work starts (cancelled at once otherwise)."""
    from pipeline.analysis import analyze
    from pipeline.errors import Cancelled, SpecError

    spec = {**clip.spec, "tfa": {"signal": "p4", "f_max_hz": 14.0}}
    try:
        analyze(clip.path, spec, should_cancel=lambda: True)
    except SpecError as err:
        return f"the pipeline rejects a spec with tfa ({err}): issue 4's time-frequency analysis is missing"
    except Cancelled:
        return None
    return None


# --- driving the pages ----------------------------------------------------------------------------------


def sign_in(tab: Tab, url: str, key: str) -> None:
    page = tab.page
    page.goto(f"{url}/#/videos")
    page.get_by_test_id("api-key").fill(key)
    page.get_by_test_id("sign-in").click()
    page.get_by_test_id("org-name").wait_for(state="visible")
    page.wait_for_function("() => location.hash === '#/videos'")


_VIDEO_IDS = "() => [...document.querySelectorAll('[data-testid=video-list] tr[data-video-id]')]" \
    ".map((r) => r.dataset.videoId)"


def upload(tab: Tab, clip_path: Path) -> str:
    """Upload through the page; the new video's id (the one row the list did not have before)."""
    page = tab.page
    before = page.evaluate(_VIDEO_IDS)
    page.get_by_test_id("upload-file").set_input_files(str(clip_path))
    page.get_by_test_id("upload-start").click()
    page.get_by_test_id("upload-done").wait_for()
    page.wait_for_function(f"(before) => ({_VIDEO_IDS})().some((id) => !before.includes(id))", arg=before)
    (new,) = [i for i in page.evaluate(_VIDEO_IDS) if i not in before]
    return new


def frame_box(page: Page) -> dict[str, float]:
    """The shown frame's box on the screen, once the image is loaded."""
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=setup-frame]');"
        " return i && i.complete && i.naturalWidth > 0; }"
    )
    return page.get_by_test_id("setup-frame").bounding_box()


def to_screen(box: dict[str, float], size: tuple[int, int], pixel: list[float]) -> tuple[float, float]:
    """Image pixel (x, y) (CONTRACT §2: (0, 0) the centre of the top-left pixel) → screen point."""
    w, h_ = size
    return box["x"] + (pixel[0] + 0.5) * box["width"] / w, box["y"] + (pixel[1] + 0.5) * box["height"] / h_


def click_points(tab: Tab, spec: dict[str, Any], size: tuple[int, int]) -> float:
    """Place every point of ``spec`` by clicking; returns the image's scale (screen px per image px).
    The frame's box is measured before each click: filling a row's inputs may scroll the page."""
    page = tab.page
    page.get_by_test_id("tool-bridge").check()
    for i, p in enumerate(spec["bridge_points"]):
        page.mouse.click(*to_screen(frame_box(page), size, p["pixel"]))
        rows = page.get_by_test_id("bridge-row")
        rows.nth(i).get_by_test_id("bridge-label").fill(p["label"])
    page.get_by_test_id("tool-reference").check()
    for i, p in enumerate(spec["reference_points"]):
        page.mouse.click(*to_screen(frame_box(page), size, p["pixel"]))
        row = page.get_by_test_id("ref-row").nth(i)
        row.get_by_test_id("ref-wx").fill(str(p["world_mm"][0]))
        row.get_by_test_id("ref-wy").fill(str(p["world_mm"][1]))
    return frame_box(page)["width"] / size[0]


def draw_wheels(tab: Tab, wheels: list[dict[str, Any]], frame: int, size: tuple[int, int]) -> None:
    """Go to ``frame`` and drag a box around each wheel."""
    page = tab.page
    page.get_by_test_id("frame-number").fill(str(frame))
    page.get_by_test_id("frame-number").press("Enter")
    page.wait_for_function(
        f"() => document.querySelector('[data-testid=setup-frame]').src.endsWith('/{frame}.jpg')"
    )
    page.get_by_test_id("tool-wheel").check()
    for w in wheels:
        box = frame_box(page)
        x, y, bw, bh = w["box_px"]
        page.mouse.move(*to_screen(box, size, [x, y]))
        page.mouse.down()
        page.mouse.move(*to_screen(box, size, [x + bw / 2, y + bh / 2]), steps=3)
        page.mouse.move(*to_screen(box, size, [x + bw, y + bh]), steps=3)
        page.mouse.up()


def set_field(page: Page, path: str, value: str | bool) -> None:
    el = page.locator(f"[data-field='{path}']").first
    group = page.locator(f"details.group:has([data-field='{path}'])")
    if group.count() and not group.evaluate("d => d.open"):
        group.locator("summary").click()  # open the collapsed settings group, as a user would
    if isinstance(value, bool):
        el.set_checked(value)
    elif el.evaluate("e => e.tagName") == "SELECT":
        el.select_option(value)
    else:
        el.fill(value)


def current_spec(page: Page) -> dict[str, Any]:
    return json.loads(page.get_by_test_id("spec-json").input_value())


def trace_names(page: Page, testid: str) -> list[str]:
    """The names of the traces of the plotly chart ``testid`` (its graph div's ``data``)."""
    return page.evaluate(
        "id => (document.querySelector(`[data-testid=${id}]`).data || []).map(t => t.name || t.type)", testid
    )


def wait_results(page: Page, compare: bool) -> None:
    page.wait_for_selector("[data-ready='1']", timeout=JOB_TIMEOUT_MS)
    if compare:
        page.wait_for_function(
            "() => { const d = document.querySelector('[data-testid=chart-displacement-baseline]');"
            " return d && !d.hidden && d.data && d.data.length > 0; }",
            timeout=JOB_TIMEOUT_MS,
        )


def shot(page: Page, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.evaluate("() => window.scrollTo(0, 0)")
    page.screenshot(path=str(path), full_page=True)
    return path


# --- the tests ------------------------------------------------------------------------------------------


def _set_up_job(tab: Tab, served: Served, clip: Clip, *, tfa: bool, wheels: bool, compare: bool) -> str:
    """Sign in, upload, place the points (and wheel boxes), fill the settings, submit: the job's id."""
    page = tab.page
    sign_in(tab, served.url, served.key)
    video_id = upload(tab, clip.path)
    page.locator(f"tr[data-video-id='{video_id}'] a.button").click()
    page.get_by_test_id("setup-frame").wait_for()
    size = (CLIP["width"], CLIP["height"])
    scale = click_points(tab, clip.spec, size)
    if wheels:
        draw_wheels(tab, clip.wheels, WHEEL_FRAME, size)
    if tfa:
        set_field(page, "tfa.enabled", True)
        set_field(page, "tfa.signal", "p4")
        set_field(page, "tfa.f_max_hz", "14")
        m = clip.spec["vbi_model"]
        set_field(page, "vbi_model.enabled", True)
        for k in ("span_mm", "span_start_mm", "vehicle_freq_hz", "mass_ratio", "speed_mm_s", "entry_s"):
            set_field(page, f"vbi_model.{k}", str(m[k]))
        set_field(page, "vbi_model.bridge_freqs_hz", ", ".join(str(f) for f in m["bridge_freqs_hz"]))
    if compare:
        page.get_by_test_id("compare-klt").check()

    # what the clicks made: the spec's points, each within one screen pixel of the truth's
    spec = current_spec(page)
    tol = 1.0 / scale + 0.05
    assert spec["frame"] == 0
    for kind in ("bridge_points", "reference_points"):
        got, want = spec[kind], clip.spec[kind]
        assert [p["id"] for p in got] == [p["id"] for p in want], (kind, got)
        for g, w in zip(got, want, strict=True):
            assert max(abs(a - b) for a, b in zip(g["pixel"], w["pixel"], strict=True)) <= tol, (g, w, tol)
    assert [p["label"] for p in spec["bridge_points"]] == [p["label"] for p in clip.spec["bridge_points"]]
    assert [p["world_mm"] for p in spec["reference_points"]] == [
        p["world_mm"] for p in clip.spec["reference_points"]
    ]
    if wheels:
        assert spec["vehicle"]["mode"] == "track" and spec["vehicle"]["frame"] == WHEEL_FRAME, spec["vehicle"]
        for g, w in zip(spec["vehicle"]["wheels"], clip.wheels, strict=True):
            assert g["id"] == w["id"]
            assert max(abs(a - b) for a, b in zip(g["box_px"], w["box_px"], strict=True)) <= 2 * tol, (g, w)
    assert spec["tracking"]["method"] == "pfp" and spec["tracking"]["window_px"] == 5

    page.mouse.move(0, 0)
    shot(page, "dashboard-setup.png" if not tfa else "dashboard-setup-tfa.png")
    width = page.evaluate("() => document.documentElement.scrollWidth")
    assert width <= DESKTOP["width"], f"the set-up page scrolls sideways: {width} px"
    page.get_by_test_id("submit-job").click()
    page.wait_for_function("() => /^#\\/jobs\\/[0-9a-f]{32}$/.test(location.hash)")
    return page.evaluate("location.hash.split('/').pop()")


def test_set_up_and_result_in_the_browser(browser: Browser, served: Served, clip: Clip) -> None:
    tab = new_tab(browser)
    page = tab.page
    try:
        job_id = _set_up_job(tab, served, clip, tfa=False, wheels=True, compare=True)
        # the jobs list: this job and its KLT baseline, updated live (ETag polls) until both succeeded
        page.locator("nav a[data-nav=jobs]").click()
        page.get_by_test_id("job-list").wait_for()
        assert page.locator("tr[data-job-id]").count() == 2
        shot(page, "dashboard-jobs-running.png")
        page.wait_for_function(
            "() => document.querySelectorAll('tr[data-job-id][data-status=succeeded]').length === 2",
            timeout=JOB_TIMEOUT_MS,
        )
        assert 304 in tab.job_polls, f"no 304 while polling unchanged jobs: {tab.job_polls}"
        shot(page, "dashboard-jobs.png")
        page.locator(f"tr[data-job-id='{job_id}'] a").first.click()
        wait_results(page, compare=True)
        assert page.locator(".badge[data-status=succeeded]").count() == 1
        n_bridge = len(clip.spec["bridge_points"])
        names = trace_names(page, "chart-displacement")
        assert len(names) == n_bridge and names[0].startswith("p1 (1/8 L)"), names
        assert len(trace_names(page, "chart-displacement-baseline")) == n_bridge
        assert trace_names(page, "chart-vehicle") == ["position x (mm)", "speed (mm/s)"]
        assert page.get_by_test_id("no-spectrogram").is_visible()
        rows = page.locator("[data-testid=summary-points] tbody tr")
        assert rows.count() == n_bridge + len(clip.spec["reference_points"])
        # the y axis of the deflection is reversed (downward)
        assert page.evaluate(
            "() => { const l = document.querySelector('[data-testid=chart-displacement]').layout;"
            " return l.yaxis.range[0] > l.yaxis.range[1]; }"
        )
        # every download answers with the session cookie
        links = page.locator("[data-testid=downloads] a[data-file]")
        files = [links.nth(i).get_attribute("data-file") for i in range(links.count())]
        assert files == ["result.json", "displacement.csv", "tracks_px.csv", "vehicle.csv"], files
        for i in range(links.count()):
            r = page.request.get(served.url + links.nth(i).get_attribute("href"))
            assert r.status == 200, (files[i], r.status)
        # the annotated video (issue 6, point 6), where the worker made one, plays
        video = page.get_by_test_id("annotated-video")
        if video.count():
            playable = "() => document.querySelector('[data-testid=annotated-video]').readyState >= 2"
            page.wait_for_function(playable, timeout=30_000)
        page.mouse.move(0, 0)
        shot(page, "dashboard-result.png")
        assert page.evaluate("() => document.documentElement.scrollWidth") <= DESKTOP["width"]

        # the same result page on a phone
        phone = new_tab(browser, PHONE)
        try:
            sign_in(phone, served.url, served.key)
            phone.page.goto(f"{served.url}/#/jobs/{job_id}")
            wait_results(phone.page, compare=True)
            phone.page.mouse.move(0, 0)
            shot(phone.page, "dashboard-result-phone.png")
            # "Reuse this spec": the set-up page with this job's points and wheel boxes, on a phone
            phone.page.get_by_test_id("reuse-spec").click()
            phone.page.wait_for_function(
                "() => document.querySelectorAll('[data-testid=bridge-row]').length === "
                f"{len(clip.spec['bridge_points'])} && "
                "document.querySelectorAll('[data-testid=wheel-row]').length === 2"
            )
            reused = current_spec(phone.page)
            assert reused["vehicle"]["frame"] == WHEEL_FRAME and reused["tracking"]["method"] == "pfp"
            frame_box(phone.page)
            shot(phone.page, "dashboard-setup-phone.png")
            width = phone.page.evaluate("() => document.documentElement.scrollWidth")
            assert width <= PHONE["width"], f"the phone page scrolls sideways: {width} px"
            assert phone.errors(NO_ANNOTATED_VIDEO_YET) == []
        finally:
            phone.page.context.close()
        assert tab.errors(NO_ANNOTATED_VIDEO_YET) == [], tab.console
    finally:
        page.context.close()


def test_spectrogram_has_a_ridge(browser: Browser, served: Served, clip: Clip) -> None:
    missing = tfa_missing(clip)
    if missing:
        pytest.skip(f"spectrogram panel not checked: {missing}")
    tab = new_tab(browser)
    try:
        _set_up_job(tab, served, clip, tfa=True, wheels=False, compare=False)
        wait_results(tab.page, compare=False)
        names = trace_names(tab.page, "chart-spectrogram")
        assert names[0] == "power" and "ridge (measured)" in names, names
        assert any(n.startswith("expected, mode") for n in names), names
        shot(tab.page, "dashboard-result-tfa.png")
        assert tab.errors(NO_ANNOTATED_VIDEO_YET) == [], tab.console
    finally:
        tab.page.context.close()


def test_spec_errors_next_to_their_fields_then_cancel(tab: Tab, served: Served, clip: Clip) -> None:
    page = tab.page
    sign_in(tab, served.url, served.key)
    video_id = upload(tab, clip.path)
    page.goto(f"{served.url}/#/videos/{video_id}/setup")
    size = (CLIP["width"], CLIP["height"])
    click_points(tab, clip.spec, size)
    set_field(page, "tracking.window_px", "4")  # must be odd
    page.get_by_test_id("ref-row").nth(1).get_by_test_id("ref-wx").fill("")  # world X missing
    page.get_by_test_id("submit-job").click()
    errors = page.get_by_test_id("field-error")
    errors.first.wait_for()
    fields = sorted(errors.nth(i).get_attribute("data-error-field") for i in range(errors.count()))
    assert "tracking.window_px" in fields, fields
    assert any(f.startswith("reference_points[1].world_mm") for f in fields), fields
    note = page.locator("[data-error-field='tracking.window_px']")
    assert "odd" in note.inner_text()
    # the note sits next to the input it names
    assert note.evaluate("n => n.previousElementSibling.dataset.field") == "tracking.window_px"
    assert page.url.endswith(f"/#/videos/{video_id}/setup"), "a refused job must not leave the page"
    shot(page, "dashboard-setup-errors.png")

    # corrected and submitted with its KLT baseline; the baseline waits behind it (one worker) and is
    # cancelled from the jobs list, then the first one too
    set_field(page, "tracking.window_px", "5")
    page.get_by_test_id("ref-row").nth(1).get_by_test_id("ref-wx").fill(
        str(clip.spec["reference_points"][1]["world_mm"][0])
    )
    page.get_by_test_id("compare-klt").check()
    page.get_by_test_id("submit-job").click()
    page.wait_for_function("() => /^#\\/jobs\\/[0-9a-f]{32}$/.test(location.hash)")
    first = page.evaluate("location.hash.split('/').pop()")
    page.locator("nav a[data-nav=jobs]").click()
    rows = page.locator("tr[data-job-id]")
    rows.first.wait_for()
    baseline = next(
        rows.nth(i).get_attribute("data-job-id")
        for i in range(rows.count())
        if rows.nth(i).get_attribute("data-job-id") != first
        and rows.nth(i).get_attribute("data-status") != "succeeded"
    )
    for job_id in (baseline, first):
        page.locator(f"tr[data-job-id='{job_id}'] [data-testid=cancel-job]").click()
    page.locator(f"tr[data-job-id='{baseline}'][data-status=cancelled]").wait_for(timeout=JOB_TIMEOUT_MS)
    notice = page.locator(f"tr[data-error-for='{baseline}']")
    assert "cancelled" in notice.inner_text()
    page.wait_for_function(
        f"() => ['cancelled', 'succeeded'].includes("
        f"document.querySelector(\"tr[data-job-id='{first}']\").dataset.status)",
        timeout=JOB_TIMEOUT_MS,
    )
    # the refused POST is the only console error (Chromium logs a 422 response)
    assert [e for e in tab.errors() if "status of 422" not in e] == []


def test_sign_out(tab: Tab, served: Served) -> None:
    page = tab.page
    sign_in(tab, served.url, served.key)
    names = {c["name"]: c for c in page.context.cookies()}
    assert names["vbi_session"]["httpOnly"] and names["vbi_session"]["sameSite"] == "Strict"
    assert not names["vbi_csrf"]["httpOnly"]
    assert served.key not in json.dumps(page.context.cookies())
    assert served.key not in page.evaluate("JSON.stringify(localStorage) + JSON.stringify(sessionStorage)")
    page.get_by_test_id("sign-out").click()
    page.get_by_test_id("api-key").wait_for()
    assert {c["name"] for c in page.context.cookies()} == set()
    # the pages want a new sign-in, and the API refuses the browser
    page.goto(f"{served.url}/#/jobs")
    page.get_by_test_id("api-key").wait_for()
    assert not page.get_by_test_id("org-name").is_visible()
    assert page.request.get(f"{served.url}/api/v1/videos").status == 401
    assert tab.errors() == []


def test_another_organisation_sees_nothing(tab: Tab, served: Served, clip: Clip) -> None:
    # organisation `default` has a video and a job (through the API with its key)
    with h.api_client(served.url, served.key) as c:
        video = h.upload_raw(c, clip.path, "private.mp4")
        job = h.create_job(c, video["id"], clip.spec)
    other = served.new_key("e2e-other-" + secrets.token_hex(4))
    page = tab.page
    sign_in(tab, served.url, other)
    assert "e2e-other-" in page.get_by_test_id("org-name").inner_text()
    page.get_by_test_id("no-videos").wait_for()
    assert "private.mp4" not in page.content()
    page.goto(f"{served.url}/#/jobs")
    page.get_by_text("No jobs yet").wait_for()
    for hash_ in (f"#/videos/{video['id']}", f"#/videos/{video['id']}/setup", f"#/jobs/{job['id']}"):
        page.goto(f"{served.url}/{hash_}")
        page.wait_for_function(f"() => location.hash === {json.dumps(hash_)}")
        page.get_by_test_id("page-error").wait_for()
        assert "Not found" in page.get_by_test_id("page-error").inner_text()
        assert "private.mp4" not in page.content()
    for path in (
        f"/api/v1/videos/{video['id']}/frames/0.jpg",
        f"/api/v1/jobs/{job['id']}/displacement.csv",
        f"/api/v1/jobs/{job['id']}/result",
    ):
        assert page.request.get(served.url + path).status == 404, path
    # the only console errors are those 404s
    assert [e for e in tab.errors() if "status of 404" not in e] == []


# --- cameras and sensor comparisons (issue 7) -------------------------------------------------------------

SENSOR_LAG_S = 0.25  # sensor time = vision time + lag


def _sensor_record(displacement_csv: str, path: Path) -> Path:
    """An LVDT and an accelerometer at p4 on the sensor's clock (200 Hz, shifted by SENSOR_LAG_S): the
    job's own displacement, and its second derivative in m/s²."""
    import numpy as np

    rows = list(csv.DictReader(displacement_csv.splitlines()))
    t = np.array([float(r["t_s"]) for r in rows])
    y = np.array([float(r["p4_dy_mm"]) if r["p4_dy_mm"] else np.nan for r in rows])
    ok = np.isfinite(y)
    ts = np.arange(-0.5, t[-1] + 0.5, 1 / 200)
    lvdt = np.interp(ts - SENSOR_LAG_S, t[ok], y[ok])
    acc = np.gradient(np.gradient(lvdt, ts), ts) / 1000.0
    with path.open("w") as fh:
        fh.write("time[s],LVDT1[mm],ACC1[m/s^2]\n")
        fh.writelines(f"{a:.5f},{b:.6f},{c:.6f}\n" for a, b, c in zip(ts, lvdt, acc, strict=True))
    return path


def test_cameras_page_and_sensor_comparison(
    browser: Browser, served: Served, clip: Clip, tmp_path: Path
) -> None:
    from pipeline.synth_board import BoardConfig, render_board

    tab = new_tab(browser)
    page = tab.page
    try:
        board = render_board(
            BoardConfig(width=320, height=240, fps=15.0, duration_s=2.0, board=(7, 5), square_mm=20.0),
            tmp_path / "board",
        )
        with h.api_client(served.url, served.key) as c:  # a finished analysis to compare against
            video = h.upload_raw(c, clip.path, "bridge.mp4")
            job = h.create_job(c, video["id"], clip.spec)
            h.poll_job(c, job["id"], h.succeeded, JOB_TIMEOUT_MS / 1000, lambda: served.proc.tail(60))
            displacement = c.get(f"/api/v1/jobs/{job['id']}/displacement.csv").text
        sign_in(tab, served.url, served.key)
        board_id = upload(tab, board.clip)

        # the Cameras page: a calibration that succeeds, and one with the wrong board size that fails
        page.locator("nav a[data-nav=cameras]").click()
        page.get_by_test_id("camera-form").wait_for()
        for n, (name, size) in enumerate((("phone 1x", "7x5"), ("wrong board", "9x6")), start=1):
            page.get_by_test_id("camera-video").select_option(board_id)
            page.get_by_test_id("camera-board").fill(size)
            page.get_by_test_id("camera-square").fill("20")
            page.get_by_test_id("camera-name").fill(name)
            page.get_by_test_id("calibrate").click()
            page.wait_for_function(f"() => document.querySelectorAll('tr[data-job-id]').length === {n}")
        row = page.locator("[data-testid=camera-list] tr[data-camera-id]")
        row.first.wait_for(timeout=JOB_TIMEOUT_MS)
        assert row.count() == 1 and "phone 1x" in row.first.inner_text()
        rms = float(row.first.get_by_test_id("camera-rms").inner_text().split()[0])
        assert 0 < rms < 0.3, rms
        error = page.get_by_test_id("calibration-error")
        error.wait_for(timeout=JOB_TIMEOUT_MS)
        assert "no 9×6 checkerboard found" in error.inner_text()
        profile_id = row.first.get_attribute("data-camera-id")
        shot(page, "dashboard-cameras.png")

        # the job set-up's Lens group picks the profile
        page.goto(f"{served.url}/#/videos/{video['id']}/setup")
        page.get_by_test_id("setup-frame").wait_for()
        set_field(page, "camera.model", "profile")
        page.wait_for_function(
            f"() => [...document.querySelectorAll('[data-field=\"camera.profile\"] option')]"
            f".some(o => o.value === '{profile_id}')"
        )
        set_field(page, "camera.profile", profile_id)
        assert current_spec(page)["camera"] == {"profile": profile_id}

        # a job's result page: compare with an LVDT and an accelerometer
        page.goto(f"{served.url}/#/jobs/{job['id']}")
        wait_results(page, compare=False)
        panel = page.get_by_test_id("sensor-compare")
        panel.scroll_into_view_if_needed()
        record = _sensor_record(displacement, tmp_path / "sensors.csv")
        page.get_by_test_id("compare-file").set_input_files(str(record))
        page.get_by_test_id("compare-map").fill("p4=LVDT1, p4=ACC1")
        page.get_by_test_id("compare-kinds").fill("ACC1=acceleration")
        page.get_by_test_id("compare-submit").click()
        result = panel.get_by_test_id("comparison-result").first
        result.wait_for(timeout=60_000)
        lag = float(result.get_by_test_id("comparison-lag").inner_text().split()[1])
        assert abs(lag - SENSOR_LAG_S) <= 1 / 200 + 1e-9, lag
        disp = result.get_by_test_id("comparison-displacement").inner_text()
        assert "LVDT1" in disp and "p4" in disp
        acc = result.get_by_test_id("comparison-acceleration").inner_text()
        assert "ACC1" in acc and "Hz" in acc
        # a bad record: the problem's message, nothing added
        bad = tmp_path / "late.csv"
        bad.write_text("time,LVDT1\n" + "".join(f"{100 + k / 100},{k}\n" for k in range(50)))
        page.get_by_test_id("compare-file").set_input_files(str(bad))
        page.get_by_test_id("compare-map").fill("p4=LVDT1")
        page.get_by_test_id("compare-kinds").fill("")
        page.get_by_test_id("compare-submit").click()
        page.get_by_test_id("compare-error").wait_for()
        assert "no overlap in time" in page.get_by_test_id("compare-error").inner_text()
        assert panel.get_by_test_id("comparison-result").count() == 1
        panel.scroll_into_view_if_needed()
        shot(page, "dashboard-compare.png")
        page.evaluate("() => document.querySelector('[data-testid=sensor-compare]').scrollIntoView()")
        page.screenshot(path=str(ARTIFACTS / "dashboard-compare-panel.png"))
        width = page.evaluate("() => document.documentElement.scrollWidth")
        assert width <= DESKTOP["width"], f"the result page scrolls sideways: {width} px"
        assert tab.errors((*NO_ANNOTATED_VIDEO_YET, r"status of 422")) == []  # 422: the bad record
    finally:
        page.context.close()


@pytest.fixture(scope="module", autouse=True)
def _keep_logs(served: Served) -> Iterator[None]:
    """The server's log beside the screenshots, for a reader of a failed run."""
    yield
    ARTIFACTS.mkdir(exist_ok=True)
    shutil.copyfile(served.root / "serve.log", ARTIFACTS / "dashboard-serve.log")


def test_video_page_says_when_its_clip_will_be_deleted(tab: Tab, served: Served, clip: Clip) -> None:
    with h.api_client(served.url, served.key) as c:
        video = h.upload_raw(c, clip.path, "retention.mp4")
    page = tab.page
    sign_in(tab, served.url, served.key)
    page.goto(f"{served.url}/#/videos/{video['id']}")
    meta = page.get_by_test_id("video-meta")
    meta.wait_for()
    assert "Raw clip deleted after" in meta.inner_text(), meta.inner_text()
    assert tab.errors() == []
