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

function metricValue(entry, metric, fallback) {
  const v = entry.summary[metric].value;
  return v === null ? fallback : v;
}

// The same order as con_bench.leaderboard.rank: success rate, SPL, fewer steps, name.
function rank(entries) {
  return entries.slice().sort((a, b) =>
    metricValue(b, "success_rate", -1) - metricValue(a, "success_rate", -1) ||
    metricValue(b, "spl", -1) - metricValue(a, "spl", -1) ||
    metricValue(a, "steps_to_goal", Infinity) - metricValue(b, "steps_to_goal", Infinity) ||
    (a.name < b.name ? -1 : a.name > b.name ? 1 : 0));
}

function failedVerification(entry) {
  return Boolean(entry.verification) && entry.verification.verdict !== "verified";
}

function metricCell(entry, metric, digits) {
  const m = entry.summary[metric];
  const td = el("td", m.value === null ? "—" : m.value.toFixed(digits), "num");
  td.dataset.sort = m.value === null ? "" : String(m.value);
  if (m.ci) td.appendChild(el("div", `[${m.ci[0].toFixed(digits)}, ${m.ci[1].toFixed(digits)}]`, "ci"));
  return td;
}

// The hidden-split success rate beside the public one: the maintainers' re-run of the agent on
// scenes nobody else can know (con-bench verify). "unverified" until that has been done.
function verificationCell(entry) {
  const record = entry.verification;
  if (!record) {
    const td = el("td", "unverified", "num unverified");
    td.dataset.sort = "";
    return td;
  }
  const value = record.hidden.success_rate.value;
  const verified = record.verdict === "verified";
  const td = el("td", value === null ? "—" : value.toFixed(3), verified ? "num verified" : "num failed");
  td.dataset.sort = value === null ? "" : String(value);
  td.appendChild(el("div", verified ? "✓ verified" : "✗ failed", "ci"));
  td.title = `${record.hidden.environments} hidden scenes, ${record.date}; rule: ${record.rule.text}`;
  return td;
}

const COLUMNS = [
  { title: "show", sortable: false },
  { title: "#", key: "rank", numeric: true },
  { title: "Agent", key: "name" },
  { title: "Authors", key: "authors" },
  { title: "Success rate", key: "success_rate", numeric: true },
  { title: "Hidden SR", key: "hidden_success_rate", numeric: true },
  { title: "Steps to goal", key: "steps_to_goal", numeric: true },
  { title: "SPL", key: "spl", numeric: true },
  { title: "Tasks", key: "tasks", numeric: true },
  { title: "Date", key: "date" },
  { title: "con-bench", key: "version" },
];

function buildRow(entry, position, onToggle, checked) {
  const tr = el("tr");
  tr.dataset.name = entry.name;
  const box = el("input");
  box.type = "checkbox";
  box.checked = checked;
  box.addEventListener("change", () => onToggle(entry, box.checked));
  const show = el("td");
  show.appendChild(box);
  tr.appendChild(show);
  const rankCell = el("td", entry.privileged || entry.human || failedVerification(entry) ? "–" : position, "num rank");
  rankCell.dataset.sort = String(position);
  tr.appendChild(rankCell);
  const name = el("td", null, "name");
  if (/^https?:\/\//.test(entry.url)) {
    const a = el("a", entry.name);
    a.href = entry.url;
    a.rel = "noopener noreferrer";
    name.appendChild(a);
  } else {
    name.textContent = entry.name;
  }
  tr.appendChild(name);
  tr.appendChild(el("td", entry.authors.join(", "), "name"));
  tr.appendChild(metricCell(entry, "success_rate", 3));
  tr.appendChild(verificationCell(entry));
  tr.appendChild(metricCell(entry, "steps_to_goal", 1));
  tr.appendChild(metricCell(entry, "spl", 3));
  const tasks = el("td", entry.summary.tasks, "num");
  tasks.dataset.sort = String(entry.summary.tasks);
  tr.appendChild(tasks);
  tr.appendChild(el("td", entry.date));
  tr.appendChild(el("td", entry.con_bench_version));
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

function buildTable(entries, caption, className, onToggle, selected) {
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
  rank(entries).forEach((entry, i) => body.appendChild(buildRow(entry, i + 1, onToggle, selected.has(entry))));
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

function renderEnv(envId, entries) {
  const section = el("section");
  section.dataset.env = envId;
  section.appendChild(el("h2", envId));
  const p = entries[0].protocol;
  section.appendChild(el("p", `${p.n_envs} ${p.split} environments × ${p.steps} steps, tasks capped at ${p.task_max_steps} steps.`));
  const failed = entries.filter(failedVerification);
  const humans = entries.filter((e) => e.human && !failedVerification(e));
  const agents = entries.filter((e) => !e.human && !failedVerification(e));
  const ranked = agents.filter((e) => !e.privileged);
  const bounds = agents.filter((e) => e.privileged);
  const selected = new Set(rank(ranked).slice(0, 4).concat(bounds));
  const svg = document.createElementNS(SVG_NS, "svg");
  svg.setAttribute("viewBox", "0 0 640 300");
  svg.setAttribute("width", "640");
  svg.setAttribute("height", "300");
  const legend = el("div", null, "legend");
  const redraw = () => drawCurves(svg, legend, entries.filter((e) => selected.has(e)));
  const onToggle = (entry, on) => { if (on) selected.add(entry); else selected.delete(entry); redraw(); };
  section.appendChild(buildTable(ranked, "Ranked", "ranked", onToggle, selected));
  if (bounds.length) section.appendChild(buildTable(bounds, "Reference bounds (privileged, not ranked)", "bounds", onToggle, selected));
  if (humans.length) section.appendChild(buildTable(humans, "Human baseline (not ranked: shorter streams)", "humans", onToggle, selected));
  if (failed.length) section.appendChild(buildTable(failed, "Failed verification (not ranked)", "failed", onToggle, selected));
  section.appendChild(el("h3", "Success rate vs context length"));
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
    for (const envId of envs) boards.appendChild(renderEnv(envId, data.entries.filter((e) => e.env_id === envId)));
    status.textContent = envs.length ? "" : "no entries yet";
    document.body.dataset.ready = "true";
  } catch (error) {
    status.textContent = `could not load leaderboard.json: ${error.message}`;
    document.body.dataset.ready = "error";
  }
}

main();
