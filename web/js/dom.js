// Building the page from data: every string that comes from the service (a model file, a run's
// label or reason, an error message) is put in the page as text, never parsed as HTML.
//
// Why: a model file is shared between labs and dropped into the data folder, a label or an
// e-stop reason is typed by anyone with the address, and an HTML string built from them runs
// whatever they say with the session's token (a model file's residuals once started a run).
// So the UI has no innerHTML and no markup in strings (tests/web/test_web_sinks.py holds every
// file to that): elements are made here, with text as text nodes, properties as properties,
// and no event handler, `javascript:` address or raw HTML a caller could slip through.
//
//     h("td", { className: "num", title: run.reason }, run.label)
//     h("a", { href: `#run/${id}` }, "Live view")
//     svg("rect", { x: 1, y: 2, width: 3, height: 4, class: "bar" }, parentSvg)

const SVG_NS = "http://www.w3.org/2000/svg";
const URL_KEYS = new Set(["href", "src", "action", "formaction", "xlink:href"]);

function checkKey(key) {
  if (/^on|^(inner|outer)html$|^srcdoc$/i.test(key)) throw new Error(`dom: ${key} is not set from data`);
}

/** An address the page may link to: its own (#view, /path, ?query), never another scheme. */
export function safeUrl(value) {
  const s = String(value);
  if (/^(#|\/(?!\/)|\?)/.test(s)) return s;
  throw new Error(`dom: ${JSON.stringify(s.slice(0, 60))} is not an address of this page`);
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false || c === "") continue;
    if (Array.isArray(c)) append(el, c);
    else el.appendChild(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/**
 * An HTML element: `props` are set as properties (className, id, title, value, checked, …),
 * `dataset` and `style` as objects, `attrs` as attributes (aria-*, colspan); children are
 * elements or text (strings and numbers become text nodes; null, false and "" are skipped).
 */
export function h(tag, props = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(props || {})) {
    if (value === undefined || value === null) continue;
    checkKey(key);
    if (key === "dataset") for (const [k, v] of Object.entries(value)) el.dataset[k] = String(v);
    else if (key === "style") for (const [k, v] of Object.entries(value)) el.style.setProperty(k, String(v));
    else if (key === "attrs") for (const [k, v] of Object.entries(value)) attr(el, k, v);
    else if (URL_KEYS.has(key)) el.setAttribute(key, safeUrl(value));
    else el[key === "class" ? "className" : key] = value;
  }
  append(el, children);
  return el;
}

/** Set one attribute (never an event handler; addresses checked). */
export function attr(el, key, value) {
  checkKey(key);
  el.setAttribute(key, URL_KEYS.has(key) ? safeUrl(value) : String(value));
  return el;
}

/** An SVG element with its attributes, appended to `parent` when given. */
export function svg(tag, attrs = {}, parent = null) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) attr(el, k, v);
  if (parent) parent.appendChild(el);
  return el;
}

/** Replace what `host` holds with `children` (as `h` takes them). */
export function fill(host, ...children) {
  host.replaceChildren();
  append(host, children);
  return host;
}

/** A table: header cells (text or [text, props]) and rows (elements). */
export function table(props, head, rows) {
  const th = (c) => (Array.isArray(c) ? h("th", c[1], c[0]) : h("th", {}, c));
  return h("table", props, h("thead", {}, h("tr", {}, head.map(th))), h("tbody", {}, rows));
}

/** A table cell with a number (right-aligned) or text. */
export const td = (content, props = {}) => h("td", props, content);
export const num = (content, props = {}) => h("td", { ...props, className: `num ${props.className || ""}`.trim() }, content);
