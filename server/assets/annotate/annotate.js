// The annotation page of the human experts: plain JavaScript over /v1/human. The annotator's key
// is kept in this tab's session storage and sent as `Authorization: Bearer`; it never goes into a
// URL. The page shows a waiting state (the server hands them out in turns across the accounts
// that asked), draws it when its environment has a drawing (draw.js), and sends the chosen
// action; the learner's request is charged when its last state is labelled.
//
// A click labels the state the person saw: every action button and the box form carry the id of
// the state they were drawn for, the shown state stays while it is still waiting (a queue read
// never swaps it for another), and when it leaves under the person's eyes (labelled by another
// annotator, or expired) the next one appears with its actions disabled for a moment, so that a
// click already on its way cannot land on a state nobody has looked at.
//
// Page options (query string of /annotate, none of them secret):
//   refresh=MS   how often the queue is read (default 500, at least 100)
//   guard=MS     how long the actions of a state that replaced a departed one stay disabled
//                (default 700)
"use strict";

(function () {
  const KEY_STORAGE = "stagger.annotate.key";
  const params = new URLSearchParams(window.location.search);
  const REFRESH_MS = Math.max(100, Number(params.get("refresh")) || 500);
  const GUARD_MS = Math.max(0, Number(params.get("guard") ?? 700));
  const NAMES = {
    cartpole: { state: ["cart position", "cart velocity", "pole angle", "pole angular velocity"],
      actions: ["push left", "push right"] },
    acrobot: { state: ["cos θ1", "sin θ1", "cos θ2", "sin θ2", "ω1", "ω2"],
      actions: ["torque −1", "no torque", "torque +1"] },
    pendulum: { state: ["cos θ", "sin θ", "angular velocity"], actions: ["torque"] },
    "mountain-car-continuous": { state: ["position", "velocity"], actions: ["force"] },
  };

  const $ = (id) => document.getElementById(id);
  const state = {
    key: null, item: null, timer: null, labels: 0, busy: false, guard: null, labelledShown: false,
  };

  // The key goes only into the Authorization header (api.js).
  const api = (path, body) => window.StaggerApi.request(state.key, path, body);

  function names(item) {
    return NAMES[item.environment] || null;
  }

  // Enables or disables the actions of the shown state.
  function armActions(armed) {
    $("item").dataset.armed = armed ? "1" : "0";
    document.querySelectorAll("#discrete-actions button, #box-send").forEach((b) => {
      b.disabled = !armed;
    });
  }

  // Shows `item`; `guarded`: it replaces a state that left without this person labelling it.
  function showItem(item, guarded) {
    state.item = item;
    clearTimeout(state.guard);
    $("idle").hidden = item !== null;
    $("item").hidden = item === null;
    if (item === null) return;
    $("item").dataset.id = String(item.id);
    $("box-action").dataset.item = String(item.id);
    $("item-title").textContent = item.expert + " · " + (item.environment || "no environment") +
      " · run " + item.run_id + " · state " + (item.index + 1) + " of " + item.of;
    const known = names(item);
    const tbody = $("values").querySelector("tbody");
    tbody.replaceChildren();
    item.state.forEach((v, i) => {
      const tr = document.createElement("tr");
      const a = document.createElement("td");
      a.textContent = known && known.state[i] ? known.state[i] : "x" + i;
      const b = document.createElement("td");
      b.className = "num";
      b.dataset.value = String(v);
      b.textContent = Number(v).toFixed(4);
      tr.append(a, b);
      tbody.appendChild(tr);
    });
    const draw = window.staggerDraw && window.staggerDraw[item.environment];
    const canvas = $("scene");
    canvas.hidden = !draw;
    if (draw) draw(canvas.getContext("2d"), canvas.width, canvas.height, item.state);
    const space = item.action_space;
    const buttons = $("discrete-actions");
    buttons.replaceChildren();
    $("box-action").hidden = space.type !== "box";
    buttons.hidden = space.type !== "discrete";
    if (space.type === "discrete") {
      $("action-hint").textContent = "one of " + space.n;
      for (let a = 0; a < space.n; a++) {
        const button = document.createElement("button");
        button.type = "button";
        button.dataset.action = String(a);
        button.dataset.item = String(item.id);
        button.textContent = a + (known && known.actions[a] ? " · " + known.actions[a] : "");
        button.addEventListener("click", () => send(item.id, a));
        buttons.appendChild(button);
      }
    } else {
      $("action-hint").textContent = space.low.length + " values within the bounds";
      const inputs = $("box-inputs");
      inputs.replaceChildren();
      space.low.forEach((lo, i) => {
        const hi = space.high[i];
        const label = document.createElement("label");
        label.textContent = (known && known.actions[i] ? known.actions[i] : "a" + i) +
          " [" + (lo === null ? "−∞" : lo) + ", " + (hi === null ? "∞" : hi) + "] ";
        const input = document.createElement("input");
        input.type = "number";
        input.step = "any";
        input.required = true;
        input.dataset.dim = String(i);
        if (lo !== null) input.min = String(lo);
        if (hi !== null) input.max = String(hi);
        label.appendChild(input);
        inputs.appendChild(label);
      });
    }
    $("expires").textContent = "Its request gives up in " +
      Math.round(item.expires_in_ms / 1000) + " s.";
    if (guarded && GUARD_MS > 0) {
      armActions(false);
      $("desk-error").textContent = "The state you were looking at was labelled by someone " +
        "else or gave up; this is another one.";
      state.guard = setTimeout(() => armActions(true), GUARD_MS);
    } else {
      armActions(true);
    }
  }

  // Labels item `id`, the one the clicked control was drawn for.
  async function send(id, action) {
    if (!state.item || state.busy || state.item.id !== id) return;
    if ($("item").dataset.armed !== "1") return;
    state.busy = true;
    try {
      await api("/v1/human/items/" + id + "/label", { action: action });
      state.labels += 1;
      // This person labelled the shown state: the next one is not a surprise.
      state.labelledShown = true;
      $("done").dataset.labels = String(state.labels);
      $("done").textContent = "You labelled " + state.labels + " state" +
        (state.labels === 1 ? "" : "s") + " in this tab.";
      $("desk-error").textContent = "";
    } catch (e) {
      // Labelled by someone else, or expired: the queue read below moves on.
      $("desk-error").textContent = e.message;
      if (e.status === 401) return signOut("the key is no longer accepted: " + e.message);
    } finally {
      state.busy = false;
    }
    await refresh();
  }

  async function refresh() {
    if (!state.key) return;
    try {
      const queue = await api("/v1/human/queue?limit=100");
      $("who").textContent = "annotator " + queue.annotator;
      $("queue-size").dataset.pending = String(queue.items.length);
      $("queue-size").textContent = queue.items.length + " waiting";
      // The shown state stays while it waits; only a departed one is replaced.
      const still = state.item && queue.items.find((i) => i.id === state.item.id);
      if (still) {
        $("expires").textContent = "Its request gives up in " +
          Math.round(still.expires_in_ms / 1000) + " s.";
      } else {
        const departed = state.item !== null && !state.labelledShown;
        state.labelledShown = false;
        showItem(queue.items.length ? queue.items[0] : null, departed);
      }
      return queue;
    } catch (e) {
      if (e.status === 401) signOut(e.message);
      else $("desk-error").textContent = e.message;
      return null;
    }
  }

  function schedule() {
    clearTimeout(state.timer);
    state.timer = setTimeout(async () => {
      if (!state.busy) await refresh();
      if (state.key) schedule();
    }, REFRESH_MS);
  }

  async function signIn(key) {
    state.key = key;
    const queue = await refresh();
    if (!queue) {
      // Refused (refresh signed out and said why) or another failure, said here.
      if (state.key) signOut($("desk-error").textContent);
      return;
    }
    sessionStorage.setItem(KEY_STORAGE, key);
    $("sign-in").hidden = true;
    $("desk").hidden = false;
    $("sign-out").hidden = false;
    schedule();
  }

  function signOut(message) {
    clearTimeout(state.timer);
    state.key = null;
    state.item = null;
    sessionStorage.removeItem(KEY_STORAGE);
    $("desk").hidden = true;
    $("sign-out").hidden = true;
    $("sign-in").hidden = false;
    $("who").textContent = "";
    $("queue-size").textContent = "";
    $("sign-in-error").textContent = message || "";
  }

  $("sign-in-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const key = $("key").value.trim();
    $("key").value = "";
    $("sign-in-error").textContent = "";
    if (key) await signIn(key);
  });
  $("sign-out").addEventListener("click", () => signOut(""));
  $("box-action").addEventListener("submit", (event) => {
    event.preventDefault();
    const values = Array.from($("box-inputs").querySelectorAll("input"))
      .map((input) => Number(input.value));
    send(Number($("box-action").dataset.item), values);
  });

  const saved = sessionStorage.getItem(KEY_STORAGE);
  if (saved) signIn(saved);
})();
