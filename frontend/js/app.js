// The console shell: hash router, station status polling, rig/event/job streams, the e-stop and
// the interlock that disables every command while the e-stop is latched (or without the rights).

import * as api from "./api.js";
import { Stream } from "./ws.js";
import { confirmDialog, h, toast } from "./ui.js";

const PAGES = {
  overview: () => import("./pages/overview.js"),
  magnetic: () => import("./pages/magnetic.js"),
  soft: () => import("./pages/soft.js"),
  runs: () => import("./pages/runs.js"),
  view3d: () => import("./pages/view3d.js"),
  jobs: () => import("./pages/jobs.js"),
};

const STREAM_RATE_HZ = 30; // display rate; the loops run faster and the server sends the latest

class Console {
  constructor() {
    this.health = null;
    this.online = false;
    this.role = null;
    this.latched = false;
    this.healthListeners = new Set();
    this.eventListeners = new Set();
    this.jobListeners = new Set();
    this.events = [];
    this.jobs = new Map();
    this.streams = {};
    this.page = null;
    this.pageName = null;
  }

  // ------------------------------------------------------------------ interlock
  // Command controls carry data-cmd="<rig>" (or "any"); a page disables one for its own reasons
  // with setOff(el, true). The interlock disables every command while the e-stop is latched,
  // for a viewer, when offline, or when the rig is not running in this server.
  rigAvailable(rig) {
    return rig === "any" || Boolean(this.health && this.health.rigs && this.health.rigs[rig]);
  }

  locked(rig) {
    if (!this.online || this.role !== "operator") return true;
    if (this.latched) return true;
    return !this.rigAvailable(rig);
  }

  interlock(root = document) {
    for (const el of root.querySelectorAll("[data-cmd]")) {
      el.disabled = this.locked(el.dataset.cmd) || el.dataset.off === "1";
    }
  }

  setOff(el, off) {
    el.dataset.off = off ? "1" : "0";
    el.disabled = this.locked(el.dataset.cmd || "any") || off;
  }

  onHealth(fn) {
    this.healthListeners.add(fn);
    if (this.health) fn(this.health);
    return () => this.healthListeners.delete(fn);
  }

  onEvents(fn) {
    this.eventListeners.add(fn);
    return () => this.eventListeners.delete(fn);
  }

  onJobs(fn) {
    this.jobListeners.add(fn);
    return () => this.jobListeners.delete(fn);
  }

  // ------------------------------------------------------------------ status
  async pollHealth() {
    try {
      const health = await api.get("/health");
      this.setOnline(true);
      this.applyHealth(health);
    } catch (err) {
      if (err.status === 401 || err.status === 403) this.showLogin(err.detail);
      this.setOnline(false, err.detail);
    }
  }

  setOnline(up, why = "") {
    const was = this.online;
    this.online = up;
    const conn = document.getElementById("conn");
    const streamsUp = Object.values(this.streams).every((s) => s.connected);
    // A rig stream that is open but silent for 2 s: the loop publishes nothing (stalled).
    const now = performance.now();
    const stale = ["magnetic", "soft"].filter((r) => {
      const s = this.streams[r];
      return s && s.connected && this.rigAvailable(r) && s.lastMessageAt && now - s.lastMessageAt > 2000;
    });
    const good = up && streamsUp && !stale.length;
    conn.textContent = !up ? "offline" : !streamsUp ? "connected · streams down" : stale.length ? `stale: ${stale.join(", ")}` : "connected";
    conn.className = `badge ${good ? "ok" : up ? "warn" : "bad"}`;
    conn.title = up ? "REST and live streams" : `server unreachable ${why}`;
    if (was !== up) this.interlock();
  }

  applyHealth(health) {
    this.health = health;
    this.role = health.role;
    const role = document.getElementById("role");
    role.textContent = health.role;
    role.className = `badge ${health.role === "operator" ? "ok" : "muted"}`;
    for (const rig of ["magnetic", "soft"]) {
      const badge = document.getElementById(`rig-${rig}`);
      const st = health.rigs[rig];
      if (!st) {
        badge.textContent = `${rig} off`;
        badge.className = "badge muted";
        continue;
      }
      const loops = Object.values(st.loops);
      const faulted = st.faults.length > 0 || loops.some((l) => l.state === "fault");
      const rate = loops.length ? loops[0].rate_hz : NaN;
      badge.textContent = `${rig} ${st.mode} ${Number.isFinite(rate) ? rate.toFixed(0) : "—"} Hz${
        st.active_run ? " ● run" : ""}`;
      badge.className = `badge ${st.estop_latched || faulted ? "bad" : "ok"}`;
    }
    this.setLatched(health.estop.latched || health.estop.engaging, health.estop);
    for (const fn of this.healthListeners) fn(health);
  }

  // Pressed is latched for the console (commands disabled, reset offered), whether or not every
  // rig has confirmed its safe state yet: "engaging" names the rigs still unconfirmed.
  setLatched(latched, estop) {
    const changed = latched !== this.latched;
    this.latched = latched;
    const banner = document.getElementById("estop-banner");
    banner.hidden = !latched;
    if (latched) {
      const since = estop && estop.since_unix_s ? new Date(estop.since_unix_s * 1000).toLocaleTimeString() : "";
      const head = `${estop && estop.reason ? ` — ${estop.reason}` : ""}${since ? ` (since ${since})` : ""}`;
      const unconfirmed = Object.entries((estop && estop.rigs_safe) || {}).filter(([, ok]) => !ok).map(([r]) => r);
      banner.textContent = estop && estop.engaging
        ? `E-STOP PRESSED${head}. Safe state not yet confirmed by: ${unconfirmed.join(", ") || "—"} `
          + "(see the overview and the event log); commands are disabled until reset."
        : `E-STOP LATCHED${head}. Both rigs are in their safe state; commands are disabled until reset.`;
    }
    document.body.classList.toggle("estopped", latched);
    const reset = document.getElementById("estop-reset");
    reset.hidden = !latched;
    reset.disabled = this.role !== "operator";
    reset.title = this.role === "operator" ? "Unlatch the e-stop" : "only an operator can reset";
    if (changed) this.interlock();
  }

  showLogin(detail) {
    const box = document.getElementById("login");
    if (!box.hidden) return;
    box.hidden = false;
    const input = h("input", { type: "password", placeholder: "token", size: 32, "aria-label": "token" });
    const go = () => {
      api.setToken(input.value.trim());
      window.location.reload();
    };
    box.replaceChildren(
      h("span", {}, `Not logged in (${detail}). Open the login URL that softmag serve printed, or paste the token: `),
      input,
      h("button", { type: "button", onclick: go }, "Log in"),
    );
  }

  async estop() {
    try {
      const out = await api.post("/estop", { reason: "console e-stop" });
      this.setLatched(out.latched || out.engaging, out);
      this.pollHealth();
    } catch (err) {
      toast(`E-stop refused: ${err.detail || err.message}`);
    }
  }

  async resetEstop() {
    const ok = await confirmDialog(
      "Reset the e-stop? The rigs resume their loops from a clean state (no run is resumed). " +
        "Make sure both rigs are clear.",
      "Reset e-stop",
    );
    if (!ok) return;
    try {
      const out = await api.post("/estop/reset", {});
      this.setLatched(out.latched, out);
      this.pollHealth();
      toast("E-stop reset", "info", 3000);
    } catch (err) {
      toast(`Reset refused: ${err.detail || err.message}`);
    }
  }

  // ------------------------------------------------------------------ streams
  openStreams() {
    for (const rig of ["magnetic", "soft"]) {
      const s = new Stream(`/ws/${rig}`, { rate_hz: STREAM_RATE_HZ });
      s.onStatus((up) => {
        if (!up && /lease/.test(s.closeReason)) {
          api.dropLease(rig);
          s.closeReason = "";
          s.setParams({ lease: null });
        }
        this.setOnline(this.online);
      });
      this.streams[rig] = s;
    }
    api.onLeaseChange((rig, id) => {
      const s = this.streams[rig];
      if (s && s.params.lease !== id) s.setParams({ lease: id || null });
    });
    const events = new Stream("/ws/events", { after_id: 0 });
    events.on((msg) => {
      if (msg.type !== "events") return;
      this.events.push(...msg.events);
      if (this.events.length > 1000) this.events.splice(0, this.events.length - 1000);
      if (msg.events.length) events.params.after_id = msg.events[msg.events.length - 1].id;
      for (const fn of this.eventListeners) fn(msg.events);
      if (msg.events.some((e) => /e-stop|estop/i.test(e.message || ""))) this.pollHealth();
      // Errors that happen while the console is open are shown on whatever page is up.
      if (this.eventsLive) {
        for (const e of msg.events) if (e.level === "error") toast(`[${e.source}] ${e.message}`);
      }
      this.eventsLive = true;
    });
    const jobs = new Stream("/ws/jobs");
    jobs.on((msg) => {
      if (msg.type !== "jobs") return;
      for (const j of msg.jobs) this.jobs.set(j.id, j);
      for (const fn of this.jobListeners) fn(msg.jobs);
    });
    this.streams.events = events;
    this.streams.jobs = jobs;
    for (const s of Object.values(this.streams)) s.open();
  }

  // ------------------------------------------------------------------ router
  async route() {
    const name = (window.location.hash.replace(/^#\/?/, "").split("?")[0] || "overview").trim();
    const key = PAGES[name] ? name : "overview";
    if (key === this.pageName) return;
    for (const a of document.querySelectorAll("#nav a")) a.classList.toggle("active", a.dataset.page === key);
    if (this.page && this.page.unmount) this.page.unmount();
    const view = document.getElementById("view");
    view.replaceChildren(h("p", { class: "hint" }, "loading…"));
    view.dataset.page = "";
    this.pageName = key;
    const mod = await PAGES[key]();
    if (this.pageName !== key) return;
    // Each page mounts into its own box: one that is left while still mounting (its data was
    // slow) only fills a detached box and is unmounted when done.
    const page = mod.page(this);
    const box = h("div", { class: "page" });
    this.page = page;
    view.replaceChildren(box);
    await page.mount(box);
    if (this.pageName !== key || this.page !== page) {
      page.unmount?.();
      return;
    }
    this.interlock(view);
    view.dataset.page = key; // the page is ready (the browser tests wait for this)
    document.title = `softmag · ${key}`;
  }

  start() {
    document.getElementById("estop").addEventListener("click", () => this.estop());
    document.getElementById("estop-reset").addEventListener("click", () => this.resetEstop());
    window.addEventListener("hashchange", () => this.route());
    this.openStreams();
    this.pollHealth().then(() => this.route());
    setInterval(() => this.pollHealth(), 1000);
  }
}

const consoleApp = new Console();
window.softmag = consoleApp; // for the browser tests and for the curious operator
consoleApp.start();
