// Draw every [data-figure] element from the JSON the server embedded. plotly.js (local, cached
// for a year under a content-hashed URL) loads async, so the page is usable before it arrives.
// When every chart is drawn the page sets the performance mark "vitaceval:charts-drawn" (its
// startTime is milliseconds since the navigation began; the browser tests read it).
const CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ["select2d", "lasso2d"] };

function draw() {
  if (!window.Plotly || document.documentElement.dataset.chartsDrawn) return;
  document.documentElement.dataset.chartsDrawn = "drawing";
  const drawn = [];
  for (const el of document.querySelectorAll("[data-figure]")) {
    const source = document.getElementById(el.dataset.figure);
    if (!source) continue;
    const fig = JSON.parse(source.textContent);
    drawn.push(window.Plotly.newPlot(el, fig.data, fig.layout, CONFIG));
  }
  Promise.all(drawn).then(() => {
    document.documentElement.dataset.chartsDrawn = "yes";
    performance.mark("vitaceval:charts-drawn");
  });
}

if (window.Plotly) draw();
else {
  // plotly.js may arrive before or after this module runs: draw as soon as it is there
  for (const s of document.querySelectorAll("script[src*='plotly']")) s.addEventListener("load", draw);
  window.addEventListener("load", draw);
}
