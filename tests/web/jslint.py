"""The web UI's one rule about the DOM, checked on its source: no string is ever parsed as HTML.

A stored string reaches the page as markup only through a sink: ``innerHTML``, ``outerHTML``,
``insertAdjacentHTML``, ``document.write``, ``srcdoc``, ``DOMParser``, a range's
``createContextualFragment``, an event-handler attribute, a ``javascript:`` address, a string
handed to ``eval``, ``Function`` or a timer, or markup written into a string to be inserted
somewhere. ``sinks(source)`` finds every one of them in a JavaScript file (comments and the
contents of strings and regular expressions are told apart from code by a small tokenizer, so
a comment or a regular expression is never taken for a sink, and markup inside a template
literal is found); ``html_sinks(text)`` does the same for the page (inline scripts, handler
and style attributes, which the Content-Security-Policy would refuse anyway).

``web/js/dom.js`` is the one module allowed to set an attribute whose name is not written
out: its ``attr`` refuses handlers (tests/web/test_web_sinks.py checks that in Chromium).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from html.parser import HTMLParser

GUARDED = "dom.js"
"""The element builder: its ``attr`` and ``svg`` set attributes by name, refusing handlers."""

BANNED = [
    (re.compile(r"\b(innerHTML|outerHTML|insertAdjacentHTML|srcdoc|createContextualFragment|"
                r"DOMParser|setHTMLUnsafe|parseHTMLUnsafe)\b"), "parses a string as HTML"),
    (re.compile(r"\bdocument\s*\.\s*(write|writeln|open)\b"), "writes a string into the page"),
    (re.compile(r"(?<![.\w])eval\s*\(|\bnew\s+Function\b|(?<![.\w])Function\s*\("),
     "runs a string as code"),
    (re.compile(r"\b(setTimeout|setInterval)\s*\(\s*[ST]\d+"), "runs a string as code"),
    (re.compile(r"\.\s*on[a-z]+\s*=(?!=)\s*[ST]\d+"), "an event handler from a string"),
]
MARKUP = re.compile(r"<\s*[A-Za-z!/?]")
SCRIPT_URL = re.compile(r"^\s*(javascript|vbscript|data)\s*:", re.I)
REGEX_BEFORE = set("(,=:[!&|?{};+-*%<>~^")
REGEX_KEYWORDS = {"return", "typeof", "case", "do", "else", "in", "of", "new", "delete", "void",
                  "throw", "yield", "await", "instanceof"}


@dataclass(frozen=True)
class Finding:
    line: int
    what: str
    text: str

    def __str__(self) -> str:
        return f"line {self.line}: {self.what}: {self.text.strip()[:100]}"


def tokenize(source: str) -> tuple[str, list[tuple[str, int, bool]]]:
    """(code, strings): the code with every string literal replaced by a placeholder ``S<n>``
    (a template literal by ``T<n>``, its ``${…}`` parts kept as code) and comments and
    regular expressions blanked; ``strings[n]`` is (its text, its line, whether it is a
    template's first piece). Lines are kept, so a placeholder's line is its literal's."""
    code: list[str] = []
    strings: list[tuple[str, int, bool]] = []
    stack: list[int] = []          # brace depth of each ${ } we are inside of
    i, n, line = 0, len(source), 1

    def last_significant() -> str:
        text = "".join(code[-40:]).rstrip()
        return text

    def read_template(i: int, first: bool) -> int:
        """From just after ` or }: a template's text up to ` or ${; returns the index after."""
        nonlocal line
        start_line, chunk = line, []
        while i < n:
            c = source[i]
            if c == "\\":
                chunk.append(source[i:i + 2])
                i += 2
                continue
            if c == "`":
                strings.append(("".join(chunk), start_line, first))
                code.append(f"T{len(strings) - 1}")
                return i + 1
            if c == "$" and source[i + 1:i + 2] == "{":
                strings.append(("".join(chunk), start_line, first))
                code.append(f"T{len(strings) - 1}(")
                stack.append(0)
                return i + 2
            if c == "\n":
                line += 1
                code.append("\n")
            chunk.append(c)
            i += 1
        raise ValueError(f"line {start_line}: unterminated template literal")

    while i < n:
        c = source[i]
        nxt = source[i + 1:i + 2]
        if c == "\n":
            line += 1
            code.append(c)
            i += 1
        elif c == "/" and nxt == "/":
            while i < n and source[i] != "\n":
                i += 1
        elif c == "/" and nxt == "*":
            end = source.index("*/", i + 2)
            newlines = source.count("\n", i, end)
            line += newlines
            code.append("\n" * newlines)
            i = end + 2
        elif c in "'\"":
            j, chunk = i + 1, []
            while source[j] != c:
                if source[j] == "\n":
                    raise ValueError(f"line {line}: unterminated string")
                chunk.append(source[j:j + 2] if source[j] == "\\" else source[j])
                j += 2 if source[j] == "\\" else 1
            strings.append(("".join(chunk), line, True))
            code.append(f" S{len(strings) - 1} ")
            i = j + 1
        elif c == "`":
            code.append(" ")
            i = read_template(i + 1, True)
        elif c == "{" and stack:
            stack[-1] += 1
            code.append(c)
            i += 1
        elif c == "}" and stack:
            if stack[-1] == 0:
                stack.pop()
                code.append(")")
                i = read_template(i + 1, False)
            else:
                stack[-1] -= 1
                code.append(c)
                i += 1
        elif c == "/":
            before = last_significant()
            word = re.search(r"[A-Za-z_$][\w$]*$", before)
            if not before or before[-1] in REGEX_BEFORE or (word and word.group()
                                                             in REGEX_KEYWORDS):
                j, in_class = i + 1, False       # a regular expression: skip it
                while source[j] != "/" or in_class:
                    if source[j] == "\\":
                        j += 1
                    elif source[j] == "[":
                        in_class = True
                    elif source[j] == "]":
                        in_class = False
                    elif source[j] == "\n":
                        raise ValueError(f"line {line}: unterminated regular expression")
                    j += 1
                j += 1
                while j < n and source[j].isalpha():
                    j += 1
                code.append(" R ")
                i = j
            else:
                code.append(c)
                i += 1
        else:
            code.append(c)
            i += 1
    return "".join(code), strings


def sinks(source: str, filename: str = "") -> list[Finding]:
    """Every place in a JavaScript module where a string could become HTML or code."""
    code, strings = tokenize(source)
    found = []
    lines = code.split("\n")

    def line_of(pos: int) -> int:
        return code.count("\n", 0, pos) + 1

    for pattern, what in BANNED:
        for m in pattern.finditer(code):
            found.append(Finding(line_of(m.start()), what, lines[line_of(m.start()) - 1]))
    for m in re.finditer(r"\.\s*setAttribute(NS)?\s*\(", code):
        args = code[m.end():m.end() + 200]
        if m.group(1):
            args = args.split(",", 1)[1] if "," in args else ""
        literal = re.match(r"\s*S(\d+)\s*,", args)
        if literal is None:
            if filename != GUARDED:
                found.append(Finding(line_of(m.start()), "an attribute named by a variable "
                                     "(only dom.js's attr, which refuses handlers)",
                                     lines[line_of(m.start()) - 1]))
            continue
        name = strings[int(literal.group(1))][0]
        if re.match(r"\s*on", name, re.I) or name.lower() in ("srcdoc", "href", "src",
                                                             "xlink:href", "style"):
            found.append(Finding(line_of(m.start()), f"sets the attribute {name!r}",
                                 lines[line_of(m.start()) - 1]))
    for text, line, first in strings:
        if MARKUP.search(text):
            found.append(Finding(line, "markup in a string", text))
        if first and SCRIPT_URL.match(text):
            found.append(Finding(line, "a script address", text))
    return sorted(found, key=lambda f: f.line)


class _Page(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.found: list[Finding] = []
        self._script_src: bool | None = None

    def handle_starttag(self, tag, attrs):
        line = self.getpos()[0]
        for name, value in attrs:
            if name.lower().startswith("on"):
                self.found.append(Finding(line, "an event-handler attribute", f"{name}={value}"))
            elif name.lower() in ("style", "srcdoc"):
                self.found.append(Finding(line, f"a {name} attribute", f"{name}={value}"))
            elif name.lower() in ("href", "src", "action", "formaction") and value \
                    and SCRIPT_URL.match(value) and value.strip() != "data:,":
                self.found.append(Finding(line, "a script address", f"{name}={value}"))
        if tag == "script":
            self._script_src = any(name == "src" for name, _ in attrs)

    def handle_data(self, data):
        if self._script_src is False and data.strip():
            self.found.append(Finding(self.getpos()[0], "an inline script", data))

    def handle_endtag(self, tag):
        if tag == "script":
            self._script_src = None


def html_sinks(text: str) -> list[Finding]:
    """Inline scripts, event-handler and style attributes and script addresses of a page."""
    page = _Page()
    page.feed(text)
    return page.found
