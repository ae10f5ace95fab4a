// Sorting (click a column header) and filtering (the selects above a table), no libraries.
"use strict";

function cellKey(row, col, numeric) {
  const td = row.cells[col];
  const raw = td.dataset.sort !== undefined ? td.dataset.sort : td.textContent.trim();
  if (!numeric) return raw.toLowerCase();
  const v = parseFloat(raw);
  return Number.isNaN(v) ? -Infinity : v;
}

function makeSortable(table) {
  const heads = table.tHead.rows[0].cells;
  Array.from(heads).forEach((th, col) => {
    th.addEventListener("click", () => {
      const numeric = th.dataset.type === "num";
      const asc = !th.classList.contains("asc");
      Array.from(heads).forEach((h) => h.classList.remove("asc", "desc"));
      th.classList.add(asc ? "asc" : "desc");
      const body = table.tBodies[0];
      const rows = Array.from(body.rows);
      rows.sort((a, b) => {
        const x = cellKey(a, col, numeric), y = cellKey(b, col, numeric);
        return (x < y ? -1 : x > y ? 1 : 0) * (asc ? 1 : -1);
      });
      rows.forEach((r) => body.appendChild(r));
    });
  });
}

function applyFilters(table, selects) {
  let shown = 0;
  const rows = Array.from(table.tBodies[0].rows);
  rows.forEach((row) => {
    const ok = selects.every((s) => {
      if (!s.value) return true;
      const have = row.dataset[s.dataset.filter] || "";
      return s.dataset.match === "word" ? have.split(" ").includes(s.value) : have === s.value;
    });
    row.hidden = !ok;
    if (ok) shown += 1;
  });
  const count = document.querySelector(`.count[data-for="${table.id}"]`);
  if (count) count.textContent = `${shown} of ${rows.length} routes`;
}

document.addEventListener("DOMContentLoaded", () => {
  document.querySelectorAll("table.sortable").forEach(makeSortable);
  document.querySelectorAll("video").forEach((v) => {
    const note = v.nextElementSibling && v.nextElementSibling.querySelector(".video-note");
    if (note) v.addEventListener("error", () => { note.hidden = false; });
  });
  document.querySelectorAll("table.filterable").forEach((table) => {
    const selects = Array.from(document.querySelectorAll("select[data-filter]"));
    selects.forEach((s) => s.addEventListener("change", () => applyFilters(table, selects)));
    applyFilters(table, selects);
  });
});
