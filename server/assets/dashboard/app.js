// The budget dashboard: plain JavaScript over the server's JSON dashboard API (/v1/dashboard/...).
// The API key is kept in this tab's session storage and sent as `Authorization: Bearer`; it never
// goes into a URL. Every number shown comes from the server, which computes it from the ledger.
//
// Page options (query string of /dashboard, none of them secret):
//   refresh=MS   how often the numbers reload (default 2000, at least 250)
//   entries=N    ledger entries per page (default 25, 1 to 1000)
"use strict";

(function () {
  const KEY_STORAGE = "stagger.dashboard.key";
  const params = new URLSearchParams(window.location.search);
  const REFRESH_MS = Math.max(250, Number(params.get("refresh")) || 2000);
  const ENTRIES_PAGE = Math.min(1000, Math.max(1, Number(params.get("entries")) || 25));
  const RUNS_PAGE = 100;

  const $ = (id) => document.getElementById(id);
  const fmt = (n) => (n === null || n === undefined ? "—" : Number(n).toLocaleString("en-US"));

  const state = {
    key: null,
    admin: false, // signed in with the admin key (sees the human experts too)
    accounts: [],
    account: null, // selected account id
    runs: [],
    runsNext: null, // cursor of the next page of runs
    runPages: 1, // pages of runs loaded
    run: null, // selected run id
    runPinned: false, // the user chose the run (else: follow the newest)
    entriesBefore: null, // cursor of the page shown (null: the newest entries)
    entriesBack: [], // cursors of the newer pages, to go back
    entriesNext: null, // cursor of the next older page
    chart: null,
    chartAccount: null,
    timer: null,
    busy: false,
    again: false,
    refreshes: 0,
  };

  // The key goes only into the Authorization header (api.js).
  const api = (path) => window.StaggerApi.request(state.key, path);

  function cell(row, text, cls, field) {
    const td = document.createElement("td");
    td.textContent = text;
    if (cls) td.className = cls;
    if (field) td.dataset.field = field;
    row.appendChild(td);
    return td;
  }

  function numCell(row, value, field) {
    const td = cell(row, fmt(value), "num", field);
    td.dataset.value = value === null || value === undefined ? "" : String(value);
    return td;
  }

  // ---------------------------------------------------------------- sign-in

  async function signIn(key) {
    state.key = key;
    const summaries = await api("/v1/dashboard/accounts");
    // The admin key may list accounts; an account key is refused there (403).
    let admin = false;
    try {
      await api("/v1/admin/accounts");
      admin = true;
    } catch (e) {
      if (e.status !== 403) throw e;
    }
    state.admin = admin;
    sessionStorage.setItem(KEY_STORAGE, key);
    $("sign-in").hidden = true;
    $("board").hidden = false;
    $("sign-out").hidden = false;
    $("who").textContent = admin ? "signed in with the admin key" : "signed in as " +
      (summaries.accounts[0] ? summaries.accounts[0].account.account_id : "an account");
    showAccounts(summaries.accounts);
    await refresh();
    state.timer = setInterval(tick, REFRESH_MS);
  }

  function signOut(message) {
    if (state.timer) clearInterval(state.timer);
    sessionStorage.removeItem(KEY_STORAGE);
    Object.assign(state, {
      key: null, accounts: [], account: null, runs: [], runsNext: null,
      runPages: 1, run: null, runPinned: false, entriesBefore: null, entriesBack: [],
      entriesNext: null, timer: null,
    });
    if (state.chart) {
      state.chart.destroy();
      state.chart = null;
      state.chartAccount = null;
    }
    state.admin = false;
    $("human").hidden = true;
    for (const id of ["accounts", "runs", "entries", "queues", "annotators"]) {
      $(id).tBodies[0].replaceChildren();
    }
    $("board").hidden = true;
    $("sign-out").hidden = true;
    $("sign-in").hidden = false;
    $("who").textContent = "";
    $("key").value = "";
    $("sign-in-error").textContent = message || "";
  }

  // ---------------------------------------------------------------- refresh

  async function tick() {
    if (state.busy) {
      state.again = true; // a click while a refresh runs: refresh once more after it
      return;
    }
    try {
      await refresh();
    } catch (e) {
      report(e);
    }
  }

  function report(e) {
    if (e.status === 401) {
      signOut("The key was refused: " + e.message);
    } else {
      $("board-error").textContent = e.message;
    }
  }

  async function refresh() {
    state.busy = true;
    try {
      const summaries = await api("/v1/dashboard/accounts");
      showAccounts(summaries.accounts);
      if (state.admin) showHuman(await api("/v1/dashboard/human"));
      if (state.account) {
        await Promise.all([loadRuns(), loadSeries()]);
        await loadEntries();
      }
      $("board-error").textContent = "";
      state.refreshes += 1;
      const updated = $("updated");
      updated.dataset.refreshes = String(state.refreshes);
      updated.textContent = "updated " + new Date().toLocaleTimeString("en-GB");
    } finally {
      state.busy = false;
      if (state.again) {
        state.again = false;
        setTimeout(tick, 0);
      }
    }
  }

  // ---------------------------------------------------------------- human experts

  // The queues of the human experts and the annotators' work (admin only; hidden when the
  // server has no human expert).
  function showHuman(stats) {
    $("human").hidden = stats.queues.length === 0;
    const queues = $("queues").tBodies[0];
    queues.replaceChildren();
    for (const q of stats.queues) {
      const tr = document.createElement("tr");
      tr.dataset.expert = q.expert;
      cell(tr, q.expert, null, "expert");
      numCell(tr, q.pending, "pending");
      cell(tr, (q.oldest_waiting_ms / 1000).toFixed(1) + " s", "num", "oldest");
      numCell(tr, q.labelled, "labelled");
      numCell(tr, q.expired_requests, "expired");
      cell(tr, (q.mean_wait_ms / 1000).toFixed(1) + " s", "num", "mean-wait");
      queues.appendChild(tr);
    }
    const annotators = $("annotators").tBodies[0];
    annotators.replaceChildren();
    for (const a of stats.annotators) {
      const tr = document.createElement("tr");
      tr.dataset.annotator = a.name;
      cell(tr, a.name, null, "name");
      numCell(tr, a.labels, "labels");
      numCell(tr, a.labels_last_minute, "per-minute");
      cell(tr, a.last_label_ms ? new Date(a.last_label_ms).toLocaleTimeString("en-GB") : "—",
        null, "last");
      annotators.appendChild(tr);
    }
  }

  // ---------------------------------------------------------------- accounts

  function showAccounts(accounts) {
    state.accounts = accounts;
    if (!state.account || !accounts.some((a) => a.account.account_id === state.account)) {
      state.account = accounts.length ? accounts[0].account.account_id : null;
      resetRuns();
    }
    const body = $("accounts").tBodies[0];
    const rows = accounts.map((a) => {
      const tr = document.createElement("tr");
      tr.dataset.account = a.account.account_id;
      if (a.account.account_id === state.account) tr.className = "selected";
      cell(tr, a.account.account_id, null, "account_id");
      cell(tr, a.account.name, null, "name");
      numCell(tr, a.usage.budget, "budget");
      numCell(tr, a.usage.spent, "spent");
      numCell(tr, a.usage.remaining, "remaining");
      numCell(tr, a.usage.offline_count, "offline_count");
      numCell(tr, a.usage.offline_cost, "offline_cost");
      numCell(tr, a.usage.interactive_count, "interactive_count");
      numCell(tr, a.usage.interactive_cost, "interactive_cost");
      numCell(tr, a.run_count, "run_count");
      numCell(tr, a.open_runs, "open_runs");
      tr.addEventListener("click", () => selectAccount(a.account.account_id));
      return tr;
    });
    body.replaceChildren(...rows);
  }

  function resetRuns() {
    state.runs = [];
    state.runsNext = null;
    state.runPages = 1;
    state.run = null;
    state.runPinned = false;
    resetEntries();
  }

  function resetEntries() {
    state.entriesBefore = null;
    state.entriesBack = [];
    state.entriesNext = null;
  }

  async function selectAccount(id) {
    if (id === state.account) return;
    state.account = id;
    resetRuns();
    await tick();
  }

  // ---------------------------------------------------------------- runs

  async function loadRuns() {
    const account = encodeURIComponent(state.account);
    let runs = [];
    let after = null;
    let next = null;
    for (let page = 0; page < state.runPages; page++) {
      const q = "?limit=" + RUNS_PAGE + (after ? "&after=" + encodeURIComponent(after) : "");
      const p = await api("/v1/dashboard/accounts/" + account + "/runs" + q);
      runs = runs.concat(p.runs);
      next = p.next_after;
      if (!next) break;
      after = next;
    }
    state.runs = runs;
    state.runsNext = next;
    if (!state.runPinned || !runs.some((r) => r.run_id === state.run)) {
      const newest = runs.length ? runs[runs.length - 1].run_id : null;
      if (newest !== state.run) {
        state.run = newest;
        state.runPinned = false;
        resetEntries();
      }
    }
    showRuns();
  }

  function showRuns() {
    $("runs-title").textContent = "of " + state.account;
    const rows = state.runs.map((r) => {
      const tr = document.createElement("tr");
      tr.dataset.run = r.run_id;
      if (r.run_id === state.run) tr.className = "selected";
      cell(tr, r.run_id, "key", "run_id");
      cell(tr, r.expert, null, "expert");
      cell(tr, r.environment || "—", null, "environment");
      cell(tr, r.label || "", null, "label");
      cell(tr, r.prices.offline + " / " + r.prices.interactive, "num", "prices");
      numCell(tr, r.budget_cap, "budget_cap");
      cell(tr, r.closed ? "closed" : "open", null, "closed");
      numCell(tr, r.usage.offline_count, "offline_count");
      numCell(tr, r.usage.interactive_count, "interactive_count");
      numCell(tr, r.usage.spent, "spent");
      numCell(tr, r.usage.remaining, "remaining");
      tr.addEventListener("click", () => selectRun(r.run_id));
      return tr;
    });
    $("runs").tBodies[0].replaceChildren(...rows);
    $("runs-more").hidden = !state.runsNext;
  }

  async function selectRun(id) {
    state.run = id;
    state.runPinned = true;
    resetEntries();
    showRuns();
    await tick();
  }

  // ---------------------------------------------------------------- entries

  async function loadEntries() {
    const body = $("entries").tBodies[0];
    if (!state.run) {
      body.replaceChildren();
      $("entries-title").textContent = "";
      $("entries-older").disabled = true;
      $("entries-newer").disabled = true;
      return;
    }
    let q = "?order=newest&limit=" + ENTRIES_PAGE;
    if (state.entriesBefore !== null) q += "&before=" + state.entriesBefore;
    const p = await api("/v1/dashboard/runs/" + encodeURIComponent(state.run) + "/entries" + q);
    state.entriesNext = p.next_before;
    $("entries-title").textContent = "of run " + state.run + " (newest first)";
    const rows = p.entries.map((e) => {
      const tr = document.createElement("tr");
      tr.dataset.entry = String(e.entry_id);
      numCell(tr, e.entry_id, "entry_id");
      cell(tr, new Date(e.created_at_ms).toLocaleString("en-GB"), null, "time");
      cell(tr, e.kind, null, "kind");
      numCell(tr, e.count, "count");
      numCell(tr, e.unit_price, "unit_price");
      numCell(tr, e.amount, "amount");
      cell(tr, e.idempotency_key, "key", "idempotency_key");
      return tr;
    });
    body.replaceChildren(...rows);
    $("entries-older").disabled = p.next_before === null || p.next_before === undefined;
    $("entries-newer").disabled = state.entriesBack.length === 0;
    $("entries-page").textContent = state.entriesBack.length === 0
      ? "newest" : "page " + (state.entriesBack.length + 1);
  }

  // ---------------------------------------------------------------- chart

  const BUCKETS = [1e3, 2e3, 5e3, 1e4, 3e4, 6e4, 3e5, 9e5, 36e5, 216e5, 864e5];

  function bucketFor(spanMs) {
    const want = spanMs / 120;
    return BUCKETS.find((b) => b >= want) || BUCKETS[BUCKETS.length - 1];
  }

  async function loadSeries() {
    const summary = state.accounts.find((a) => a.account.account_id === state.account);
    const since = summary ? summary.account.created_at_ms : Date.now();
    const bucket = bucketFor(Math.max(60e3, Date.now() - since));
    const s = await api("/v1/dashboard/series?account_id=" + encodeURIComponent(state.account) +
      "&bucket=" + bucket + "ms");
    const xs = [];
    const total = [];
    const offline = [];
    const interactive = [];
    let off = 0;
    let int = 0;
    if (s.buckets.length) {
      xs.push(s.buckets[0].start_ms / 1000);
      total.push(0);
      offline.push(0);
      interactive.push(0);
    }
    for (const b of s.buckets) {
      off += b.offline_cost;
      int += b.interactive_cost;
      xs.push((b.start_ms + s.bucket_ms) / 1000);
      total.push(b.cumulative);
      offline.push(off);
      interactive.push(int);
    }
    const chartDiv = $("chart");
    chartDiv.dataset.points = String(s.buckets.length);
    chartDiv.dataset.total = String(total.length ? total[total.length - 1] : 0);
    $("chart-title").textContent = "of " + state.account + ", cumulative credits, " +
      (bucket >= 6e4 ? bucket / 6e4 + " min" : bucket / 1e3 + " s") + " buckets";
    $("chart-empty").hidden = s.buckets.length > 0;
    const data = [xs, total, offline, interactive];
    if (!window.uPlot) return; // the chart library did not load; the tables still work
    if (state.chart && state.chartAccount === state.account) {
      state.chart.setData(data);
      return;
    }
    if (state.chart) state.chart.destroy();
    const opts = {
      width: Math.max(320, chartDiv.clientWidth || 800),
      height: 260,
      scales: { x: { time: true } },
      axes: [{}, { label: "credits", size: 70 }],
      series: [
        {},
        { label: "spent", stroke: "#1d2430", width: 2 },
        { label: "offline", stroke: "#2f6fd6", width: 1.5 },
        { label: "interactive", stroke: "#d6742f", width: 1.5 },
      ],
    };
    state.chart = new window.uPlot(opts, data, chartDiv);
    state.chartAccount = state.account;
  }

  // ---------------------------------------------------------------- wiring

  function wire() {
    $("sign-in-form").addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const key = $("key").value.trim();
      if (!key) return;
      $("sign-in-error").textContent = "";
      $("sign-in-button").disabled = true;
      try {
        await signIn(key);
      } catch (e) {
        signOut(e.status === 401 || e.status === 403
          ? "The key was refused: " + e.message : "Cannot sign in: " + e.message);
      } finally {
        $("sign-in-button").disabled = false;
      }
    });
    $("sign-out").addEventListener("click", () => signOut(""));
    $("runs-more").addEventListener("click", async () => {
      state.runPages += 1;
      await tick();
    });
    $("entries-older").addEventListener("click", async () => {
      if (state.entriesNext === null || state.entriesNext === undefined) return;
      state.entriesBack.push(state.entriesBefore);
      state.entriesBefore = state.entriesNext;
      await tick();
    });
    $("entries-newer").addEventListener("click", async () => {
      if (!state.entriesBack.length) return;
      state.entriesBefore = state.entriesBack.pop();
      await tick();
    });
    window.addEventListener("resize", () => {
      if (state.chart) state.chart.setSize({ width: Math.max(320, $("chart").clientWidth), height: 260 });
    });
    const saved = sessionStorage.getItem(KEY_STORAGE);
    if (saved) {
      signIn(saved).catch((e) => signOut(e.status === 401 ? "The key was refused: " + e.message
        : "Cannot sign in: " + e.message));
    }
  }

  wire();
})();
