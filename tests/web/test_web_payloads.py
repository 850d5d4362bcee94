"""0 scripts run by the UI from any stored string (issue 18, item 2).

A model file dropped into the data folder's ``models/`` with HTML in ``fit.residuals[].step``
was rendered unescaped by calibrate.js: opening ``#calibrate/<name>`` ran its script, which
started a run with the session's token. Here HTML and script are planted in every string the
UI shows: model files (description, provenance, fit fields, residuals; one of them valid, the
others with markup in typed fields), run labels, an e-stop reason, the rig's name (in the top
bar, the reports and the runs' warnings), the policies' cards, an adopted plan's policy and
warnings, a route's argument. Then every view is opened, and the test watches for any dialog,
any script run (the payloads call ``alert`` and mark ``window``), any request but the page's own
reading of the API (no POST at all: the page is only looked at), any element or handler
attribute a payload would create, and anything the Content-Security-Policy had to refuse. It
also checks that the strings did reach the views, as text.
"""

from __future__ import annotations

import json
import shutil
import urllib.error
import urllib.parse

import pytest

from br2lab.control.policy import policy_dir
from br2lab.physics.modelfile import nominal_model_file
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.web.webui import Server, expect

pytestmark = pytest.mark.browser


def payload(tag: str) -> str:
    """HTML that would run (and mark the page) if inserted as markup anywhere: in text, in an
    attribute (it closes one first), in SVG."""
    return (f'"><img src=/xss-probe/{tag} onerror="alert(\'{tag}\');window.xss=1">'
            f"<xss-probe>{tag}</xss-probe><svg onload=alert('{tag}')></svg>")


def shown(tag: str) -> str:
    """What of ``payload(tag)`` a person reads where it is shown as text."""
    return f"<xss-probe>{tag}</xss-probe>"


RIG = f"""name = {json.dumps(payload("rig"))}
[digitizer]
kind = "sim"
noise_m = 0.0
[run]
settle_s = 0.05
samples_per_step = 2
sample_rate_hz = 100.0
"""


def model_files(folder) -> None:
    """A valid model file with markup in every free string, and files with markup in typed
    fields (refused by the service: their refusals, which quote the value, are shown)."""
    folder.mkdir(parents=True)
    base = nominal_model_file().to_dict()
    residual = {"run": 1, "step": 0, "measured_m": [0.1, 0.0, -0.25], "before_m": 0.01,
                "after_m": 0.001, "held_out_m": None}
    fit = {"params": ["bend_stiffness_nm2"], "pressures": "commanded", "n_points": 1,
           "rms_before_m": 0.01, "rms_m": 0.001, "kfold_rms_m": None, "folds": 0,
           "max_m": 0.001, "iterations": 3, "seconds": 0.5, "residuals": [residual]}
    files = {
        "strings": base | {"description": payload("description"), "fit": fit, "provenance": {
            "kind": "fitted", "source": payload("source"), "created_utc": payload("created"),
            "base_model": "nominal", "runs": [1], "points": 1}},
        # the attack of issue 18: a residual's step
        "residual-step": base | {"fit": fit | {"residuals": [residual | {
            "step": payload("step")}]}, "provenance": {"kind": "fitted", "runs": [1]}},
        "typed": base | {"fit": fit | {"pressures": payload("pressures"),
                                       "n_points": payload("points"),
                                       "iterations": payload("iterations")},
                         "provenance": {"kind": payload("kind"), "base_hash": payload("hash")}},
        "unit": base | {"params": base["params"] | {"length_m": {"value": 0.31,
                                                                 "unit": payload("unit")}}},
    }
    for name, data in files.items():
        (folder / f"{name}.json").write_text(json.dumps(data | {"name": name}))


def policies(folder) -> None:
    """The shipped policies, the improved one's card with markup in what the UI shows of it,
    and a folder whose name is markup (not a policy's name)."""
    for name in ("improved", "paper"):
        shutil.copytree(policy_dir() / name, folder / name)
    card_path = folder / "improved" / "card.json"
    card = json.loads(card_path.read_text())
    card |= {"preset": payload("preset"), "seed": payload("seed"),
             "trained_load_g": payload("trained")}
    card_path.write_text(json.dumps(card))
    odd = folder / payload("dir").replace("/", "")
    shutil.copytree(policy_dir() / "paper", odd)


@pytest.fixture(scope="module")
def planted(tmp_path_factory, playwright_browser):
    """A service whose every stored string holds markup; its run ids by what they are."""
    folder = tmp_path_factory.mktemp("web-payloads")
    (folder / "rig.toml").write_text(RIG)
    model_files(folder / "data" / "models")
    policies(folder / "policies")
    s = Server(folder, rig=folder / "rig.toml",
               env={"BR2LAB_POLICY_DIR": str(folder / "policies")})
    runs = {}
    try:
        runs["calibration"] = s.api("POST", "/calibrations", {
            "load_g": 0, "points": 6, "settle_s": 0.01, "label": payload("cal")}, auth=True)["id"]
        s.wait_run(runs["calibration"])
        runs["estopped"] = s.run(PAPER_WAYPOINTS, settle_s=2.0, label=payload("label"),
                                 wait=False)
        s.wait_run(runs["estopped"], states=("running",))
        s.api("POST", "/estop", {"reason": payload("reason")})
        s.wait_run(runs["estopped"])
        s.make_idle()
        runs["estimate"] = s.api("POST", "/load-estimates", {
            "points": 2, "settle_s": 0.01, "label": payload("estimate")}, auth=True)["id"]
        s.wait_run(runs["estimate"])
        plan = s.api("POST", "/plan", {"waypoints": PAPER_WAYPOINTS[:2], "method": "exact"})
        plan |= {"policy": payload("policy"), "policy_hash": payload("policy-hash"),
                 "warnings": [payload("warning")], "meta": {"note": payload("meta")}}
        try:                   # refused now (a policy is a name); once it ran, as it was
            runs["adopted"] = s.api("POST", "/runs", {"plan": plan, "settle_s": 0.01,
                                                      "label": payload("adopted")},
                                    auth=True)["id"]
            s.wait_run(runs["adopted"])
        except urllib.error.HTTPError as exc:
            assert exc.code == 422
        yield s, runs
    finally:
        s.stop()


def watch(page) -> dict:
    """What would show a payload at work: dialogs, requests, policy refusals."""
    seen = {"dialogs": [], "requests": [], "refused": []}

    def dialog(d):
        seen["dialogs"].append(d.message)
        d.dismiss()

    page.on("dialog", dialog)
    page.on("request", lambda r: seen["requests"].append((r.method, r.url)))
    page.on("console", lambda m: seen["refused"].append(m.text)
            if "Content Security Policy" in m.text else None)
    return seen


CREATED = """() => {
    const all = [...document.querySelectorAll('*')];
    return {
        probes: document.querySelectorAll('xss-probe').length,
        images: document.querySelectorAll('img').length,
        handlers: all.filter((e) => [...e.attributes].some((a) => /^on/i.test(a.name)))
            .map((e) => e.outerHTML.slice(0, 120)),
        marked: window.xss === 1,
    };
}"""


def test_no_string_from_the_service_runs_or_becomes_markup_in_any_view(ui, planted):
    server, runs = planted
    ui.server = server
    page = ui.page
    seen = watch(page)
    ui.open("/#plan")
    page.wait_for_function("() => document.body.dataset.ready === '1'", timeout=60_000)
    ids = sorted(runs.values())
    views = [                       # (route, what shows it is drawn, strings it shows)
        ("#plan", ("#rig-conn", "rig"), ["rig"]),
        ("#history", ("#runs-table", "run"), ["label", "cal", "estimate", "reason"]),
        *[(f"#history/{i}", ("#report-title", f"Run {i}"), []) for i in ids],
        *[(f"#run/{i}", ("#run-title", f"Run {i}"), []) for i in ids],
        (f"#compare/{','.join(map(str, ids))}", ("#compare-title", "side by side"), []),
        ("#calibrate", ("#models-table", "strings"), ["cal"]),
        ("#calibrate/strings", ("#card-title", "Model strings"),
         ["description", "created"]),
        *[(f"#calibrate/{name}", ("#model-card", f"Model {name}"), [])
          for name in ("residual-step", "typed", "unit")],
        ("#calibrate/" + urllib.parse.quote(payload("route"), safe=""),
         ("#model-card .field-error", shown("route")), ["route"]),
    ]
    texts = []
    for view, (ready, words), expected in views:
        page.evaluate("(h) => { location.hash = h; }", view)
        expect(page.locator(ready).first).to_contain_text(words, timeout=60_000)
        page.wait_for_timeout(300)                 # an image's error, an SVG's load: fired
        created = page.evaluate(CREATED)
        assert created == {"probes": 0, "images": 0, "handlers": [], "marked": False}, \
            (view, created)
        text = page.inner_text("body")
        texts.append(text)
        for tag in expected:
            assert shown(tag) in text, (view, tag)
    everything = "\n".join(texts)
    for tag in ("rig", "label", "reason", "cal", "estimate", "description",
                "created", "step", "kind", "unit"):
        assert shown(tag) in everything or payload(tag)[:40] in everything, tag
    titles = page.evaluate("() => [...document.querySelectorAll('#policy option')]"
                           ".map((o) => o.title).join(' ')")
    assert "<xss-probe>preset</xss-probe>" in titles          # the card's text, as text
    assert seen["dialogs"] == []
    assert seen["refused"] == []
    assert [r for r in seen["requests"]
            if urllib.parse.urlsplit(r[1]).path.startswith("/xss-probe")] == []   # an <img>
    assert [r for r in seen["requests"] if r[0] != "GET"] == []        # nothing started
    assert all(urllib.parse.urlsplit(url).netloc == urllib.parse.urlsplit(server.url).netloc
               for _, url in seen["requests"])
