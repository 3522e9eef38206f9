// Renders leaderboard.json. Every string from the JSON goes through textContent (never innerHTML),
// so an entry named "<img src=x onerror=alert(1)>" shows as exactly that text.
"use strict";

const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
const SVG_NS = "http://www.w3.org/2000/svg";

function el(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (className) node.className = className;
  return node;
}

// ``text`` into ``node`` with each word in a span that never breaks (a name may wrap between its
// words, never inside one, "stable-baselines3" included); text nodes only, as everywhere.
function appendWords(node, text) {
  for (const part of String(text).split(/(\s+)/)) {
    if (!part) continue;
    node.appendChild(/^\s+$/.test(part) ? document.createTextNode(part) : el("span", part, "word"));
  }
  return node;
}

// The figures an entry is ordered by: its hidden-scene ones once verified, else its public ones.
function rankingFigures(entry) {
  const record = entry.verification;
  return record && record.hidden ? record.hidden : entry.summary;
}

function metricValue(entry, metric, fallback) {
  const v = rankingFigures(entry)[metric].value;
  return v === null ? fallback : v;
}

// The same order as con_bench.leaderboard.board.rank: success rate, SPL, fewer steps (hidden figures once
// verified). Array.prototype.sort is stable, so an exact tie keeps the file's order: the earlier
// submission first.
function rank(entries) {
  return entries.slice().sort((a, b) =>
    metricValue(b, "success_rate", -1) - metricValue(a, "success_rate", -1) ||
    metricValue(b, "spl", -1) - metricValue(a, "spl", -1) ||
    metricValue(a, "steps_to_goal", Infinity) - metricValue(b, "steps_to_goal", Infinity));
}

// The same groups as con_bench.leaderboard.board.standing, in the order they are shown.
const STANDINGS = [
  ["ranked", "Ranked (verified; ordered by the hidden scenes)"],
  ["awaiting verification", "Awaiting verification (not ranked)"],
  ["awaiting re-verification", "Awaiting re-verification with the current key (not ranked)"],
  ["privileged", "Reference bounds (privileged, not ranked)"],
  ["human", "Human baseline (not ranked: shorter streams)"],
  ["failed", "Failed verification (not ranked)"],
];

function standing(entry, rankingKeyId) {
  const record = entry.verification;
  if (record && record.verdict === "failed") return "failed";
  if (entry.human) return "human";
  if (entry.privileged) return "privileged";
  if (!record || record.verdict !== "verified") return "awaiting verification";
  if (record.key_id !== rankingKeyId) return "awaiting re-verification";
  return "ranked";
}

function figureCell(m, digits) {
  const td = el("td", !m || m.value === null ? "—" : m.value.toFixed(digits), "num");
  // the figure is the cell's first child (a text node), its CI a div after it
  td.dataset.sort = !m || m.value === null ? "" : String(m.value);
  if (m && m.ci) td.appendChild(el("div", `[${m.ci[0].toFixed(digits)}, ${m.ci[1].toFixed(digits)}]`, "ci"));
  return td;
}

function publicCell(entry, metric, digits) {
  return figureCell(entry.summary[metric], digits);
}

// Hidden-scene figures: the maintainers' re-run of the agent on scenes nobody else can know
// (con-bench verify). Empty until that has been done.
function hiddenCell(entry, metric, digits) {
  const record = entry.verification;
  const td = figureCell(record && record.hidden ? record.hidden[metric] : null, digits);
  td.classList.add("hidden");
  return td;
}

// The memory dividend (con-bench verify): steps to goal with the agent's memory wiped at every task
// start over steps with it kept, on the same hidden scenes, with a paired 95% CI.
function memoryCell(entry) {
  const record = entry.verification;
  if (!record || !record.hidden) {
    const td = el("td", "", "num");
    td.dataset.sort = "";
    return td;
  }
  const memory = record.memory;
  if (!memory || !memory.measured) {
    const td = el("td", "—", "num unverified");
    td.dataset.sort = "";
    td.appendChild(el("div", memory ? "not measured" : "old record", "ci note"));
    td.title = memory ? memory.reason : "verified before con-bench measured the memory dividend";
    return td;
  }
  const ratio = memory.paired.steps_to_goal.ratio;
  const td = figureCell(ratio, 2);
  td.firstChild.textContent = ratio.value === null ? "—" : `×${ratio.value.toFixed(2)}`;
  td.classList.add("hidden");
  const p = memory.paired;
  const signed = (m, digits) => (m.value === null ? "—" : `${m.value >= 0 ? "+" : ""}${m.value.toFixed(digits)}`);
  td.title = `memory wiped at every task start (by ${memory.wipe}()), paired over ${p.environments} hidden scenes: ` +
    `steps ${p.steps_to_goal.reference} → ${p.steps_to_goal.other}; SR ${signed(p.success_rate.difference, 3)}, ` +
    `SPL ${signed(p.spl.difference, 3)}, goals per 1000 steps ${signed(p.goals_per_1000_steps.difference, 2)} when wiped`;
  return td;
}

function rerunJudged(record) {
  const rerun = record.public_rerun;
  return rerun.submitted_platform === rerun.platform;
}

function verificationCell(entry, rankingKeyId) {
  const record = entry.verification;
  if (!record) {
    const td = el("td", "unverified", "unverified");
    td.dataset.sort = "";
    return td;
  }
  const verified = record.verdict === "verified";
  const td = el("td", verified ? "✓ verified" : "✗ failed", verified ? "verified" : "failed");
  td.dataset.sort = record.verdict;
  const notes = [];
  if (record.key_id !== rankingKeyId) notes.push(`other key (${record.key_id})`);
  if (!rerunJudged(record)) notes.push("public re-run not judged: other platform");
  if (notes.length) td.appendChild(el("div", notes.join("; "), "ci note"));
  td.title = `${record.hidden ? record.hidden.environments : 0} hidden scenes, ${record.date}; ` +
    `public re-run: ${record.public_rerun.identical_streams}/${record.public_rerun.streams} streams identical; ` +
    `rule: ${record.rule.text}`;
  return td;
}

const COLUMNS = [
  { title: "show", sortable: false },
  { title: "#", key: "rank", numeric: true },
  { title: "Agent", key: "name" },
  { title: "Authors", key: "authors" },
  { title: "Hidden SR", key: "hidden_success_rate", numeric: true },
  { title: "Hidden SPL", key: "hidden_spl", numeric: true },
  { title: "Hidden steps", key: "hidden_steps_to_goal", numeric: true },
  { title: "Hidden goals / 1000 steps", key: "hidden_goals_per_1000_steps", numeric: true },
  { title: "Memory: steps × when wiped", key: "memory", numeric: true },
  { title: "Public SR", key: "success_rate", numeric: true },
  { title: "Public steps", key: "steps_to_goal", numeric: true },
  { title: "Public SPL", key: "spl", numeric: true },
  { title: "Verification", key: "verification" },
  { title: "Date", key: "date" },
];

function buildRow(entry, position, ranked, onToggle, checked, rankingKeyId) {
  const tr = el("tr");
  tr.dataset.name = entry.name;
  const box = el("input");
  box.type = "checkbox";
  box.checked = checked;
  box.addEventListener("change", () => onToggle(entry, box.checked));
  const show = el("td");
  show.appendChild(box);
  tr.appendChild(show);
  const rankCell = el("td", ranked ? position : "–", "num rank");
  rankCell.dataset.sort = String(position);
  tr.appendChild(rankCell);
  const name = el("td", null, "name");
  if (/^https?:\/\//.test(entry.url)) {
    const a = appendWords(el("a"), entry.name);
    a.href = entry.url;
    a.rel = "noopener noreferrer";
    name.appendChild(a);
  } else {
    appendWords(name, entry.name);
  }
  tr.appendChild(name);
  tr.appendChild(appendWords(el("td", null, "name authors"), entry.authors.join(", ")));
  tr.appendChild(hiddenCell(entry, "success_rate", 3));
  tr.appendChild(hiddenCell(entry, "spl", 3));
  tr.appendChild(hiddenCell(entry, "steps_to_goal", 1));
  tr.appendChild(hiddenCell(entry, "goals_per_1000_steps", 2));
  tr.appendChild(memoryCell(entry));
  const publicSR = publicCell(entry, "success_rate", 3);
  publicSR.title = `${entry.summary.tasks} tasks finished on the public test scenes (${entry.summary.cut_off_tasks} cut off)`;
  tr.appendChild(publicSR);
  tr.appendChild(publicCell(entry, "steps_to_goal", 1));
  tr.appendChild(publicCell(entry, "spl", 3));
  tr.appendChild(verificationCell(entry, rankingKeyId));
  const date = el("td", entry.date);
  date.appendChild(el("div", `v${entry.con_bench_version}`, "ci"));
  date.title = `made with con-bench ${entry.con_bench_version}`;
  date.dataset.sort = entry.date;
  tr.appendChild(date);
  return tr;
}

function sortBy(table, column, th) {
  const tbody = table.tBodies[0];
  const ascending = th.getAttribute("aria-sort") !== "ascending";
  for (const other of table.tHead.rows[0].cells) other.removeAttribute("aria-sort");
  th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
  const index = COLUMNS.indexOf(column);
  const value = (row) => {
    const cell = row.cells[index];
    return cell.dataset.sort !== undefined ? cell.dataset.sort : cell.textContent;
  };
  const rows = Array.from(tbody.rows);
  rows.sort((a, b) => {
    const x = value(a), y = value(b);
    let order;
    if (column.numeric) {
      const nx = x === "" ? Infinity : Number(x), ny = y === "" ? Infinity : Number(y);
      order = nx - ny;
    } else {
      order = x.localeCompare(y);
    }
    return ascending ? order : -order;
  });
  for (const row of rows) tbody.appendChild(row);
}

function buildTable(entries, caption, className, onToggle, selected, rankingKeyId) {
  const table = el("table", null, className);
  table.appendChild(el("caption", caption));
  const head = table.createTHead().insertRow();
  for (const column of COLUMNS) {
    const th = el("th", column.title);
    if (column.sortable !== false) {
      th.className = "sortable";
      th.addEventListener("click", () => sortBy(table, column, th));
    }
    head.appendChild(th);
  }
  const body = table.createTBody();
  const ranked = className === "ranked";
  rank(entries).forEach((entry, i) =>
    body.appendChild(buildRow(entry, i + 1, ranked, onToggle, selected.has(entry), rankingKeyId)));
  return table;
}

function drawCurves(svg, legend, entries) {
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  while (legend.firstChild) legend.removeChild(legend.firstChild);
  const W = 640, H = 300, L = 50, R = 25, T = 10, B = 40;
  const maxX = Math.max(1, ...entries.flatMap((e) => e.curve.map((b) => b.end)));
  const x = (v) => L + (v / maxX) * (W - L - R);
  const y = (v) => T + (1 - v) * (H - T - B);
  const line = (x1, y1, x2, y2, colour) => {
    const l = document.createElementNS(SVG_NS, "line");
    l.setAttribute("x1", x1); l.setAttribute("y1", y1); l.setAttribute("x2", x2); l.setAttribute("y2", y2);
    l.setAttribute("stroke", colour);
    svg.appendChild(l);
  };
  const label = (text, px, py, anchor) => {
    const t = document.createElementNS(SVG_NS, "text");
    t.setAttribute("x", px); t.setAttribute("y", py); t.setAttribute("font-size", "11");
    t.setAttribute("text-anchor", anchor || "middle");
    t.textContent = text;
    svg.appendChild(t);
  };
  for (let v = 0; v <= 1.0001; v += 0.25) {
    line(L, y(v), W - R, y(v), "#eee");
    label(v.toFixed(2), L - 5, y(v) + 4, "end");
  }
  line(L, y(0), W - R, y(0), "#999");
  line(L, y(0), L, y(1), "#999");
  for (let i = 0; i <= 5; i++) label(String(Math.round((maxX * i) / 5)), x((maxX * i) / 5), H - B + 15);
  label("context length (stream step at which the task started)", (L + W - R) / 2, H - 5);
  entries.forEach((entry, i) => {
    const colour = COLOURS[i % COLOURS.length];
    const bins = entry.curve.filter((b) => b.success_rate.value !== null);
    const mid = (b) => (b.start + b.end) / 2;
    if (bins.length && bins.every((b) => b.success_rate.ci)) {
      const band = document.createElementNS(SVG_NS, "polygon");
      const upper = bins.map((b) => `${x(mid(b))},${y(b.success_rate.ci[1])}`);
      const lower = bins.slice().reverse().map((b) => `${x(mid(b))},${y(b.success_rate.ci[0])}`);
      band.setAttribute("points", upper.concat(lower).join(" "));
      band.setAttribute("fill", colour);
      band.setAttribute("fill-opacity", "0.15");
      svg.appendChild(band);
    }
    const path = document.createElementNS(SVG_NS, "polyline");
    path.setAttribute("points", bins.map((b) => `${x(mid(b))},${y(b.success_rate.value)}`).join(" "));
    path.setAttribute("fill", "none");
    path.setAttribute("stroke", colour);
    path.setAttribute("stroke-width", "2");
    svg.appendChild(path);
    const item = el("span");
    const swatch = el("span", null, "swatch");
    swatch.style.background = colour;
    item.appendChild(swatch);
    item.appendChild(document.createTextNode(entry.name + (entry.privileged ? " (privileged)" : "")));
    legend.appendChild(item);
  });
}

function renderEnv(envId, entries, rankingKeyId) {
  const section = el("section");
  section.dataset.env = envId;
  section.appendChild(el("h2", envId));
  const p = entries[0].protocol;
  section.appendChild(el("p", `${p.n_envs} ${p.split} environments × ${p.steps} steps, tasks capped at ${p.task_max_steps} steps.`));
  const groups = new Map(STANDINGS.map(([group]) => [group, []]));
  for (const entry of entries) groups.get(standing(entry, rankingKeyId)).push(entry);
  const selected = new Set(rank(groups.get("ranked")).slice(0, 4).concat(groups.get("privileged")));
  const svg = document.createElementNS(SVG_NS, "svg");
  svg.setAttribute("viewBox", "0 0 640 300");
  svg.setAttribute("width", "640");
  svg.setAttribute("height", "300");
  const legend = el("div", null, "legend");
  const redraw = () => drawCurves(svg, legend, entries.filter((e) => selected.has(e)));
  const onToggle = (entry, on) => { if (on) selected.add(entry); else selected.delete(entry); redraw(); };
  for (const [group, caption] of STANDINGS) {
    const members = groups.get(group);
    if (group !== "ranked" && !members.length) continue;
    const className = group === "ranked" ? "ranked" : group === "privileged" ? "bounds" : group === "human" ? "humans"
      : group === "failed" ? "failed" : "awaiting";
    // In a window narrower than the table, the table scrolls in its own box, not the page.
    const box = el("div", null, "table-box");
    box.appendChild(buildTable(members, caption, className, onToggle, selected, rankingKeyId));
    section.appendChild(box);
  }
  section.appendChild(el("h3", "Success rate vs context length (public test scenes)"));
  section.appendChild(svg);
  section.appendChild(legend);
  redraw();
  return section;
}

async function main() {
  const status = document.getElementById("status");
  try {
    const response = await fetch("leaderboard.json", { cache: "no-store" });
    if (!response.ok) throw new Error(`HTTP ${response.status}`);
    const data = await response.json();
    if (!data || !Array.isArray(data.entries)) throw new Error("no 'entries' list");
    const boards = document.getElementById("boards");
    const envs = Array.from(new Set(data.entries.map((e) => e.env_id))).sort();
    const rankingKeyId = data.ranking_key_id || null;
    for (const envId of envs) {
      boards.appendChild(renderEnv(envId, data.entries.filter((e) => e.env_id === envId), rankingKeyId));
    }
    document.getElementById("ranking-key").textContent = rankingKeyId || "none yet";
    status.textContent = envs.length ? "" : "no entries yet";
    document.body.dataset.ready = "true";
  } catch (error) {
    status.textContent = `could not load leaderboard.json: ${error.message}`;
    document.body.dataset.ready = "error";
  }
}

main();
