"""No string from the service is ever parsed as HTML by the web UI (issue 18, item 2).

A model file dropped into the data folder's ``models/`` with HTML in ``fit.residuals[].step``
was rendered by ``web/js/calibrate.js`` into a template string (``${r.step + 1}``) and set as
``innerHTML``: opening ``#calibrate/<name>`` ran its script, which started a run with the
session's token. The UI now builds every element with ``web/js/dom.js``; these tests hold every
file of ``web/`` to that (``tests/web/jslint.py``), show that the lint finds what calibrate.js
did, and check in Chromium that dom.js refuses event handlers and script addresses.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.web.jslint import html_sinks, sinks

WEB = Path(__file__).resolve().parents[2] / "web"

OLD_CALIBRATE = (Path(__file__).parent / "data" / "calibrate-before-issue-18.js").read_text()
"""``showCard`` of web/js/calibrate.js before this fix: the residuals' rows, then the sink."""


@pytest.mark.parametrize("path", sorted(p.name for p in (WEB / "js").glob("*.js")))
def test_no_module_of_the_ui_parses_a_string_as_html(path):
    source = (WEB / "js" / path).read_text()
    assert [str(f) for f in sinks(source, path)] == []


def test_the_page_has_no_inline_script_handler_or_style():
    assert [str(f) for f in html_sinks((WEB / "index.html").read_text())] == []


def test_the_lint_finds_what_calibrate_js_did():
    found = sinks(OLD_CALIBRATE, "calibrate.js")
    lines = {f.line: f.what for f in found}
    assert lines.get(2) == "markup in a string"          # the residuals' rows, ${r.step + 1}
    assert any(f.line == 5 and f.what == "parses a string as HTML" for f in found)


@pytest.mark.parametrize("snippet, what", [
    ('el.insertAdjacentHTML("beforeend", label);', "parses a string as HTML"),
    ("box.outerHTML = reason;", "parses a string as HTML"),
    ("frame.srcdoc = text;", "parses a string as HTML"),
    ("document.write(label);", "writes a string into the page"),
    ("new DOMParser().parseFromString(x, 'text/html');", "parses a string as HTML"),
    ("range.createContextualFragment(x);", "parses a string as HTML"),
    ("eval(x);", "runs a string as code"),
    ("const f = new Function('return 1');", "runs a string as code"),
    ('setTimeout("go()", 10);', "runs a string as code"),
    ('img.onerror = "alert(1)";', "an event handler from a string"),
    ('el.setAttribute("onclick", code);', "sets the attribute 'onclick'"),
    ('el.setAttribute("ONLOAD", code);', "sets the attribute 'ONLOAD'"),
    ('a.setAttribute("href", link);', "sets the attribute 'href'"),
    ("el.setAttribute(name, value);", "an attribute named by a variable (only dom.js's attr, "
                                      "which refuses handlers)"),
    ('el.setAttributeNS(null, "onload", code);', "sets the attribute 'onload'"),
    ("const row = '<td>' + run.label + '</td>';", "markup in a string"),
    ('const row = "< img src=x>";', "markup in a string"),
    ("const t = `${a}<b>${b}</b>`;", "markup in a string"),
    ("const t = `x ${cond ? `<i>${y}</i>` : ''}`;", "markup in a string"),
    ('link.href = "javascript:alert(1)";', "a script address"),
    ("link.href = ` JavaScript:${code}`;", "a script address"),
])
def test_the_lint_finds_every_kind_of_sink(snippet, what):
    assert {f.what for f in sinks(snippet, "view.js")} == {what}


@pytest.mark.parametrize("snippet", [
    "// innerHTML would be wrong here: <b>never</b>\nx.textContent = y;",
    "/* el.innerHTML = `<td>` */ x.textContent = y;",
    "const re = /[&<>\"'`]/g; const s = 'a'; x.textContent = s.replace(re, '');",
    "const ratio = a / b / c; const t = `${a / 2}`;",
    "if (x < y && y > z) x.textContent = `${x} < ${y}`;",
    'el.setAttribute("aria-invalid", "true");',
    "const s = `${n} < 3 cm`;",
    "return /^#(?:.*&)?token=([^&]*)/.test(h);",
    "es.onerror = () => { done = true; };",
])
def test_the_lint_takes_comments_regular_expressions_and_text_for_what_they_are(snippet):
    assert [str(f) for f in sinks(snippet, "view.js")] == []


def test_only_dom_js_sets_attributes_by_name():
    assert sinks("el.setAttribute(key, String(value));", "dom.js") == []


@pytest.mark.parametrize("page, what", [
    ("<script>alert(1)</script>", "an inline script"),
    ('<button onclick="go()">x</button>', "an event-handler attribute"),
    ('<div style="color:red">x</div>', "a style attribute"),
    ('<a href="javascript:go()">x</a>', "a script address"),
])
def test_the_page_lint_finds_inline_code(page, what):
    assert {f.what for f in html_sinks(page)} == {what}


def test_dom_js_refuses_handlers_and_script_addresses(ui):
    """The builder is the one place that sets attributes by name: it must refuse what would
    run (an ``on…`` handler, raw HTML, a ``javascript:`` address), and put text in as text."""
    page = ui.open("/#plan")
    page.wait_for_function("() => document.body.dataset.ready === '1'")
    out = page.evaluate("""async () => {
        const { attr, h, svg } = await import('/js/dom.js');
        const tries = {
            onclick: () => h('div', { onclick: 'window.hit = 1' }),
            onClickProp: () => h('div', { onClick: () => 0 }),
            innerHTML: () => h('div', { innerHTML: '<b>x</b>' }),
            attrOnload: () => attr(document.createElement('img'), 'onload', 'window.hit = 1'),
            svgOnload: () => svg('svg', { onload: 'window.hit = 1' }),
            jsHref: () => h('a', { href: 'javascript:window.hit = 1' }),
            svgHref: () => svg('a', { href: 'javascript:window.hit = 1' }),
            otherSite: () => h('a', { href: '//example.org/x' }),
            srcdoc: () => h('iframe', { srcdoc: '<script>window.hit = 1</script>' }),
        };
        const refused = {};
        for (const [k, f] of Object.entries(tries)) {
            try { f(); refused[k] = false; } catch (e) { refused[k] = true; }
        }
        const text = h('p', { title: '"><img src=x>' }, '<img src=x onerror="window.hit = 1">', 3);
        return { refused, html: text.outerHTML, children: text.children.length,
                 ok: h('a', { href: '#run/3' }).getAttribute('href') };
    }""")
    assert out["refused"] == {k: True for k in out["refused"]}, out["refused"]
    assert out["children"] == 0 and "&lt;img" in out["html"], out["html"]
    assert out["ok"] == "#run/3"
    assert page.evaluate("window.hit") is None
