// Signing in to the dashboard. Once the service has any token, every /api request needs one: this script
// wraps fetch and WebSocket so that a 401 (or a socket refused before it opens) brings up a sign-in
// dialog; the token typed there goes once to POST /api/session, which sets an HttpOnly cookie on /api
// that every later request and WebSocket carries by itself. The token is never kept by the page (no
// storage, no URL). Reads refused with 401 are retried after sign-in; actions are not (an action the user
// pressed minutes ago must not happen by itself later). The header badge shows who is signed in and their
// role (GET /api/session), with Sign out (DELETE /api/session). A viewer sees action buttons disabled.
// Loaded before every other script so their fetch and WebSocket calls go through here.
"use strict";

(() => {
  const realFetch = window.fetch.bind(window);
  const RealWebSocket = window.WebSocket;
  const READ_ONLY = "viewer: read-only";
  // Buttons that act (their requests are POST/DELETE, refused to viewers); rows' buttons by their text.
  const ACTIONS = "#start, #stop, #calibrate, #loc-start, #loc-stop, #wrist-calibrate, #match-run, #jog-stop,"
    + " #panel-jog button.jog-move, #pos-form button, #jog-run-start, #estop, #estop-reset";
  const ROW_ACTIONS = [["#history", "Fit"], ["#positions", "Delete"]];

  const session = { info: null, signIns: 0, signOuts: 0, dialogShown: 0 };
  window.touchtraceSession = session;
  const sockets = new Set(); // open /api WebSockets, closed at sign-out
  let waiters = [];          // resolvers of reads waiting for a sign-in
  const pendingReads = new Map(); // url -> promise of its retried response (polls do not pile up)

  const el = (id) => document.getElementById(id);
  const apiUrl = (input) => {
    const url = new URL(typeof input === "string" || input instanceof URL ? input : input.url, location.href);
    return url.origin.replace(/^ws/, "http") === location.origin && /^\/api(\/|$)/.test(url.pathname) ? url : null;
  };

  // -- fetch: a 401 asks for a token; reads are retried once signed in ------------------------------------
  window.fetch = async (input, init = {}) => {
    const retry = input instanceof Request ? input.clone() : input;
    const signInsBefore = session.signIns;
    const res = await realFetch(input, init);
    const url = apiUrl(input);
    if (!url) return res;
    const method = String(init.method || (input instanceof Request ? input.method : "GET")).toUpperCase();
    const isSession = url.pathname === "/api/session";
    if (res.status === 403 && method !== "GET" && !isSession) notice(await forbiddenText(res.clone()));
    if (res.status !== 401 || isSession) return res;
    // A 401 to a request sent before a sign-in that has since succeeded (a slow reply) says nothing of
    // the session now: a read goes again with the cookie (through here, so a real 401 still asks), and
    // an action is only reported refused. Asking again would bring the dialog back after a good sign-in.
    const read = method === "GET" || method === "HEAD";
    if (session.signIns !== signInsBefore && session.info && session.info.signed_in) {
      return read ? window.fetch(retry, init) : res;
    }
    askForToken();
    if (!read) return res; // the caller says it was refused
    const key = url.href;
    if (!pendingReads.has(key)) {
      pendingReads.set(key, signedIn().then(() => realFetch(retry, init)).finally(() => pendingReads.delete(key)));
    }
    return (await pendingReads.get(key)).clone();
  };

  async function forbiddenText(res) {
    let detail = "";
    try { detail = (await res.json()).detail || ""; } catch { detail = ""; }
    const role = session.info && session.info.role;
    return role === "viewer" ? `${READ_ONLY}: this needs an operator token (${detail || "403 forbidden"})`
      : `refused (403): ${detail || "forbidden"}`;
  }

  const signedIn = () => new Promise((resolve) => waiters.push(resolve));

  // -- WebSockets: a socket closed before it ever opened may have been refused (401): ask the session -------
  function GuardedWebSocket(url, protocols) {
    const ws = protocols === undefined ? new RealWebSocket(url) : new RealWebSocket(url, protocols);
    if (!apiUrl(String(url))) return ws;
    let opened = false;
    ws.addEventListener("open", () => { opened = true; sockets.add(ws); });
    ws.addEventListener("close", () => { sockets.delete(ws); if (!opened) checkSession(); });
    return ws;
  }
  GuardedWebSocket.prototype = RealWebSocket.prototype;
  for (const k of ["CONNECTING", "OPEN", "CLOSING", "CLOSED"]) GuardedWebSocket[k] = RealWebSocket[k];
  window.WebSocket = GuardedWebSocket;

  let checking = null;
  function checkSession() {
    if (!checking) checking = refresh().finally(() => { checking = null; });
    return checking;
  }

  async function refresh() {
    let res;
    try { res = await realFetch("/api/session", { credentials: "same-origin" }); } catch { return; } // service away
    if (res.status === 401) { show(null); askForToken(); return; }
    if (res.ok) show(await res.json());
  }

  // -- the header badge --------------------------------------------------------------------------------
  function show(info) {
    session.info = info;
    const badge = el("session-badge"), out = el("sign-out");
    if (!info) {
      badge.textContent = "signed out"; badge.className = "badge off"; out.hidden = true;
    } else if (!info.auth_required) {
      badge.textContent = "no sign-in needed"; badge.className = "badge"; out.hidden = true;
    } else {
      badge.textContent = info.signed_in ? `${info.name} · ${info.role}` : "signed out";
      badge.className = `badge ${info.signed_in ? "on" : "off"}`;
      out.hidden = !(info.signed_in && info.via === "session");
    }
    badge.title = info && info.signed_in ? `signed in as ${info.name} (${info.role}, by ${info.via})` : "";
    document.body.dataset.role = info && info.role ? info.role : "";
    applyRole();
  }

  // -- viewers: action buttons disabled, whatever the panels' scripts set later -------------------------------
  function actionButtons() {
    const found = [...document.querySelectorAll(ACTIONS)];
    for (const [within, text] of ROW_ACTIONS) {
      for (const b of document.querySelectorAll(`${within} button`)) if (b.textContent === text) found.push(b);
    }
    return found;
  }

  function applyRole() {
    if (!(session.info && session.info.role === "viewer")) return;
    for (const b of actionButtons()) {
      if (!b.dataset.viewerForced) { b.dataset.viewerForced = "1"; b.dataset.ownTitle = b.title; }
      if (!b.disabled) b.disabled = true;
      if (b.title !== READ_ONLY) b.title = READ_ONLY;
    }
  }
  new MutationObserver(applyRole).observe(document.documentElement,
    { subtree: true, childList: true, attributes: true, attributeFilter: ["disabled"] });

  // -- the sign-in dialog ----------------------------------------------------------------------------------
  function askForToken() {
    const dialog = el("signin");
    if (dialog.open) return;
    show(null);
    el("signin-message").textContent = "";
    el("signin-message").classList.remove("error");
    dialog.showModal();
    session.dialogShown += 1;
    el("signin-token").focus();
  }

  async function signIn(ev) {
    ev.preventDefault();
    const input = el("signin-token"), msg = el("signin-message"), button = el("signin-submit");
    const token = input.value.trim();
    if (!token) return;
    button.disabled = true;
    msg.classList.remove("error");
    msg.textContent = "signing in…";
    try {
      const res = await realFetch("/api/session", {
        method: "POST", headers: { "Content-Type": "application/json" }, credentials: "same-origin",
        body: JSON.stringify({ token }),
      });
      let data = null;
      try { data = await res.json(); } catch { data = null; }
      if (!res.ok) {
        const why = res.status === 401 ? "this token is not known here (wrong, or revoked)"
          : res.status === 422 ? "not a token (1-128 characters)" : (data && data.detail) || res.statusText;
        msg.textContent = `sign-in refused (${res.status}): ${why}`;
        msg.classList.add("error");
        input.select();
        return;
      }
      input.value = ""; // the page keeps no copy: the HttpOnly cookie stands for it from now on
      const wasViewer = document.querySelector("[data-viewer-forced]") !== null;
      if (wasViewer && data.role !== "viewer") { location.reload(); return; } // the panels set their buttons afresh
      el("signin").close();
      show(data);
      session.signIns += 1;
      const ready = waiters; waiters = [];
      for (const resolve of ready) resolve();
      document.dispatchEvent(new CustomEvent("touchtrace:signed-in", { detail: data })); // sockets reconnect now
    } catch (err) {
      msg.textContent = `sign-in failed: ${err.message}`;
      msg.classList.add("error");
    } finally {
      button.disabled = false;
    }
  }

  async function signOut() {
    try {
      await realFetch("/api/session", { method: "DELETE", headers: { "Content-Type": "application/json" },
        credentials: "same-origin" });
    } catch (err) {
      notice(`sign-out failed: ${err.message}`);
      return;
    }
    session.signOuts += 1;
    for (const ws of [...sockets]) ws.close(); // a signed-out page watches nothing; they reconnect once signed in
    document.dispatchEvent(new CustomEvent("touchtrace:signed-out"));
    await refresh();
  }

  let noticeTimer = null;
  function notice(text) {
    const n = el("session-notice");
    n.textContent = text;
    n.hidden = false;
    clearTimeout(noticeTimer);
    noticeTimer = setTimeout(() => { n.hidden = true; }, 10_000);
  }

  el("signin-form").addEventListener("submit", signIn);
  el("signin").addEventListener("cancel", (ev) => ev.preventDefault()); // Escape would leave a page that cannot load
  el("sign-out").addEventListener("click", signOut);
  refresh();
})();
