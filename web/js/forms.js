// Forms: the one mapper from an API field error to the place it is shown, the dialogs, and
// requests that need the token.
//
// Why one mapper: every view's form gets 422s whose `loc` names a field ("waypoints.2.1",
// "feedback.tolerance_m", "runs"), and the operator must see each message next to what it
// names. A field's error box is `.field-error[data-field="<path>"]` and its input carries
// `name="<path>"`; the longest path with a box wins, so "waypoints.2.1" lands in row 3's box
// (with its axis) and marks that one input, and "feedback.tolerance_m" lands by the feedback
// tolerance (or, without a box of its own, by "feedback").
//
// Dialogs are opened with show(), not showModal(): a modal dialog makes the rest of the page
// inert, and the e-stop in the top bar must take a click whatever is open.

import { ApiError, request, token } from "./api.js";
import { $, $$, parseNumber } from "./state.js";

const cssq = (s) => String(s).replace(/["\\]/g, "\\$&");

/** Clear the errors of a scope (an element holding .field-error elements). */
export function clearErrors(scope = document) {
  for (const e of $$(".field-error", scope)) e.textContent = "";
  for (const e of $$("[aria-invalid=true]", scope)) e.removeAttribute("aria-invalid");
}

function append(box, text) {
  box.textContent = (box.textContent ? `${box.textContent}; ` : "") + text;
}

/** Show `message` by the field `path` names, inside `scope`; false if it has no place there. */
export function showFieldError(path, message, scope = document) {
  const form = scope === document ? null : scope.closest("[data-form]");
  const mine = (el) => scope === document || el.closest("[data-form]") === form;
  const find = (sel) => $$(sel, scope).filter(mine);
  const parts = String(path).split(".");
  for (let n = parts.length; n >= 1; n--) {
    const key = parts.slice(0, n).join(".");
    const box = find(`.field-error[data-field="${cssq(key)}"]`)[0];
    if (!box) continue;
    const labels = box.dataset.labels ? box.dataset.labels.split(",") : [];
    const rest = parts.slice(n).map((p, i) => (i === 0 && /^\d+$/.test(p) && labels[Number(p)]) || p).join(".");
    append(box, (rest ? `${rest}: ` : "") + message);
    const exact = find(`[name="${cssq(path)}"]`);
    const inputs = exact.length ? exact : find(`[name="${cssq(key)}"], [name^="${cssq(key)}."]`);
    for (const input of inputs) input.setAttribute("aria-invalid", "true");
    return true;
  }
  return false;
}

/** Show an API error by its fields inside `scope`; what has no field goes to `fallback`. */
export function showApiError(err, fallback, scope = document) {
  const fields = err instanceof ApiError ? err.fields : {};
  const rest = [];
  if (Object.keys(fields).length) {
    for (const [f, msg] of Object.entries(fields)) {
      if (!f || !showFieldError(f, msg, scope)) rest.push(f ? `${f}: ${msg}` : msg);
    }
  } else {
    rest.push(err.status ? `${err.message} (HTTP ${err.status})` : err.message);
  }
  if (rest.length && fallback) append(fallback, rest.join("; "));
}

// -- dialogs ----------------------------------------------------------------------------------

export function openDialog(d, focus) {
  d.returnValue = "";
  d.show();
  $("#backdrop").hidden = false;
  d.addEventListener("close", () => {
    if (!$$("dialog[open]").length) $("#backdrop").hidden = true;
  }, { once: true });
  const target = focus ? $(focus) : d.querySelector("input, textarea, button");
  if (target) target.focus();
}

/** Ask; resolves true for OK. The cancel button has the focus, so Enter does not confirm. */
export function confirmDialog(title, text, okLabel = "OK") {
  const d = $("#confirm-dialog");
  $("#confirm-title").textContent = title;
  const body = $("#confirm-text");
  body.replaceChildren();
  for (const line of Array.isArray(text) ? text : [text]) {
    const p = document.createElement("p");
    p.textContent = line;
    body.appendChild(p);
  }
  $("#confirm-ok").textContent = okLabel;
  openDialog(d, "#confirm-dialog button[value=cancel]");
  return new Promise((resolve) => d.addEventListener("close", () => resolve(d.returnValue === "ok"), { once: true }));
}

// -- the token --------------------------------------------------------------------------------

let tokenAsk = null;
/** Ask for the token (one dialog at a time); true if one was given. */
export function askToken(message = "") {
  if (tokenAsk) return tokenAsk;
  const d = $("#token-dialog");
  $("#token-error").textContent = message;
  $("#token-input").value = "";
  openDialog(d, "#token-input");
  tokenAsk = new Promise((resolve) => {
    d.addEventListener("close", () => {
      tokenAsk = null;
      const value = $("#token-input").value.trim();
      if (d.returnValue === "ok" && value) token.set(value);
      renderTokenStatus();
      resolve(d.returnValue === "ok" && Boolean(value));
    }, { once: true });
  });
  return tokenAsk;
}

export function renderTokenStatus() {
  const b = $("#token-button");
  b.textContent = token.get() ? "token ✓" : "no token: set…";
  b.classList.toggle("missing", !token.get());
}

/** A request that needs the token: asks for it when missing or refused, then tries again. */
export async function authed(method, path, body) {
  if (!token.get() && !(await askToken("This needs the API token."))) {
    throw new ApiError(401, { detail: "no token given: enter the token the server printed" }, path);
  }
  try {
    return await request(method, path, { body, auth: true });
  } catch (err) {
    if (err.status !== 401) throw err;
    token.clear();
    if (!(await askToken("The service refused the token; enter it again."))) throw err;
    return request(method, path, { body, auth: true });
  }
}

/** A number field of a form: the value, or NaN after marking it (`what` says what it takes). */
export function numberField(input, path, what, scope = document, parse = parseNumber) {
  const text = input.value.trim();
  const v = text === "" ? NaN : parse(text);
  if (!Number.isFinite(v)) showFieldError(path, text === "" ? `is empty (${what})` : `"${text}" is not a number (${what})`, scope);
  return v;
}
