"""The report.html template (jinja2), kept as a module constant so it ships with the package code."""

REPORT_HTML = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>nvsaug QA report — {{ title }}</title>
<style>
 body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 24px auto; max-width: 1240px;
        color: #222; line-height: 1.4; padding: 0 16px; }
 h1 { margin-bottom: 4px; } h2 { border-bottom: 2px solid #ddd; padding-bottom: 4px; margin-top: 36px; }
 table { border-collapse: collapse; margin: 8px 0 16px; font-size: 13px; }
 th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
 th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
 .verdict { font-size: 20px; padding: 12px 16px; border-radius: 6px; margin: 12px 0; }
 .pass { background: #d8f3dc; } .warn { background: #fff3bf; } .fail { background: #ffd6d6; }
 .nc { background: #eee; color: #666; }
 .status-pass { color: #1b7a33; font-weight: bold; } .status-warn { color: #9a6b00; font-weight: bold; }
 .status-fail { color: #b00020; font-weight: bold; } .status-nc { color: #777; }
 img.plot { max-width: 100%; border: 1px solid #eee; margin: 6px 0; }
 .note { color: #666; font-style: italic; } .small { font-size: 12px; color: #555; }
 .thumbs td { text-align: center; } code { background: #f5f5f5; padding: 0 3px; }
</style>
</head>
<body>
<h1>Dataset QA report</h1>
<div class="small">nvsaug {{ version }} · generated {{ generated }} · inputs: {% for d in inputs.datasets %}<code>{{ d }}</code> {% endfor %}
{% if inputs.recon %}· recon <code>{{ inputs.recon }}</code>{% endif %} {% if inputs.field %}· field <code>{{ inputs.field }}</code>{% endif %}</div>

<div class="verdict {{ cls(verdict.overall) }}"><b>Verdict: {{ verdict.overall | upper }}</b> — {{ verdict.summary }}</div>

<h2>Checks and thresholds</h2>
<table>
<tr><th>section</th><th>check</th><th>value</th><th>rule</th><th>if missed</th><th>status</th></tr>
{% for c in verdict.checks %}
<tr><td>{{ c.section }}</td><td>{{ c.check }}</td><td class="num">{{ fmt(c.value) }} {{ c.unit }}</td>
<td>{{ c.op }} {{ c.threshold }} {{ c.unit }}</td><td>{{ c.severity }}</td>
<td class="status-{{ cls(c.status) }}">{{ c.status }}{% if c.note %} <span class="note">({{ c.note }})</span>{% endif %}</td></tr>
{% endfor %}
</table>

<h2>Datasets</h2>
<table>
<tr><th>dataset</th><th>kind</th><th>images</th><th>camera</th><th>path</th><th>per-image render stats found</th></tr>
{% for d in datasets %}
<tr><td>{{ d.label }}</td><td>{{ d.kind }}</td><td class="num">{{ d.count }}</td><td>{{ d.camera }}</td>
<td><code>{{ d.path }}</code></td><td>{% for k, v in d.stats_columns.items() %}{{ k }} ← <code>{{ v }}</code><br>{% else %}—{% endfor %}</td></tr>
{% endfor %}
</table>
{% for d in datasets %}{% if d.mask %}
<div class="small">{{ d.label }} — static-overlay mask <code>{{ d.mask.file }}</code> ({{ d.mask.method }}{% if d.mask.source %}: <code>{{ d.mask.source }}</code>{% endif %}): {{ pct(d.mask.masked_share) }} of each image masked (red), kept out of SfM features and field training</div>
<img class="plot" src="{{ img(d.mask.plot) }}" alt="mask {{ d.label }}">
{% endif %}{% endfor %}
{% for d in datasets %}{% if d.gallery %}
<div class="small">{{ d.label }} — sample images</div>
<img class="plot" src="{{ img(d.gallery) }}" alt="gallery {{ d.label }}">
{% endif %}{% endfor %}

<h2>Coverage</h2>
<img class="plot" src="{{ img(plots.coverage) }}" alt="camera positions">
<img class="plot" src="{{ img(plots.view_dirs) }}" alt="viewing directions">
<img class="plot" src="{{ img(plots.depth_hist) }}" alt="depth histogram">
{% if plots.standoff_hist %}<img class="plot" src="{{ img(plots.standoff_hist) }}" alt="standoff histogram">{% endif %}
<p>Standoff source: {{ coverage.standoff_source or "not computed" }}.</p>
<table>
<tr><th>dataset</th><th>kind</th><th>n</th><th>depth −z median [p5, p95] (m)</th><th>standoff median [p5, p95] (m)</th><th>x range (m)</th><th>y range (m)</th></tr>
{% for lab, d in coverage.datasets.items() %}
<tr><td>{{ lab }}</td><td>{{ d.kind }}</td><td class="num">{{ d.count }}</td>
<td class="num">{{ fmt(d.depth.median) }} [{{ fmt(d.depth.p5) }}, {{ fmt(d.depth.p95) }}]</td>
<td class="num">{{ fmt(d.standoff.median) }} [{{ fmt(d.standoff.p5) }}, {{ fmt(d.standoff.p95) }}]</td>
<td class="num">{{ fmt(d.x.min) }} … {{ fmt(d.x.max) }}</td><td class="num">{{ fmt(d.y.min) }} … {{ fmt(d.y.max) }}</td></tr>
{% endfor %}
</table>
{% if coverage.structure %}
<p>Structure (recon points, n = {{ coverage.structure.points }}): seen by camera frames {{ pct(coverage.structure.seen_by_camera) }};
{% if coverage.structure.seen_only_by_generated is not none %}<b>seen only by generated views {{ pct(coverage.structure.seen_only_by_generated) }}</b>;
seen by generated views {{ pct(coverage.structure.seen_by_generated) }};{% endif %} unseen {{ pct(coverage.structure.unseen) }}.</p>
<img class="plot" src="{{ img(plots.structure) }}" alt="structure seen">
{% endif %}
{% for n in coverage.notes %}<p class="note">{{ n }}</p>{% endfor %}

<h2>Registration and alignment</h2>
{% if not registration.available %}<p class="note">{{ registration.note }}</p>{% else %}
<table>
<tr><th>registered fraction</th><td class="num">{{ pct(registration.registered_fraction) }}</td>
<th>images in / registered</th><td class="num">{{ fmt(registration.images_in) }} / {{ fmt(registration.images_registered) }}</td></tr>
<tr><th>reprojection error</th><td class="num">{{ fmt(registration.reprojection_error_px) }} px</td>
<th>alignment scale</th><td class="num">{{ fmt(registration.alignment_scale) }}</td></tr>
<tr><th>alignment residual RMSE / median / max</th><td class="num">{{ fmt(registration.alignment_rmse_m) }} / {{ fmt(registration.alignment_median_m) }} / {{ fmt(registration.alignment_max_m) }} m</th>
<th>inliers</th><td class="num">{{ fmt(registration.alignment_inliers) }}</td></tr>
</table>
{% set r = registration.residuals %}
{% if r.available %}
<p>Per-frame residuals of the aligned SfM poses (RECON/dataset) against <code>{{ r.source_dataset }}</code>: {{ r.frames_compared }} frames,
position median {{ fmt(r.position_m.median) }} m, RMSE {{ fmt(r.rmse_m) }} m (inliers {{ fmt(r.rmse_inliers_m) }} m), angle median {{ fmt(r.angle_deg.median) }}°;
{{ r.outlier_count }} outlier(s) above {{ fmt(r.outlier_threshold_m) }} m; {{ r.unregistered_count }} frame(s) not registered.</p>
<img class="plot" src="{{ img(plots.residuals) }}" alt="residuals over time">
{% if r.outliers %}<table><tr><th>outlier frame</th><th>residual (m)</th><th>angle (deg)</th></tr>
{% for o in r.outliers[:50] %}<tr><td>{{ o.image }}</td><td class="num">{{ fmt(o.residual_m) }}</td><td class="num">{{ fmt(o.angle_deg) }}</td></tr>{% endfor %}</table>{% endif %}
{% if r.unregistered %}<p class="small">Not registered: {{ r.unregistered[:40] | join(", ") }}{% if r.unregistered | length > 40 %} …{% endif %}</p>{% endif %}
{% else %}<p class="note">Residuals: {{ r.note }}</p>{% endif %}
<details><summary>RECON report.json and alignment.json (all fields)</summary>
<table>{% for k, v in registration.report.items() %}<tr><td>report.{{ k }}</td><td>{{ v }}</td></tr>{% endfor %}
{% for k, v in registration.alignment.items() %}<tr><td>alignment.{{ k }}</td><td>{{ v }}</td></tr>{% endfor %}</table></details>
{% for n in registration.notes %}<p class="note">{{ n }}</p>{% endfor %}
{% endif %}

<h2>Fidelity of the field at held-out real frames</h2>
{% if not fidelity.available %}<p class="note">{{ fidelity.note }}</p>{% else %}
<p>PSNR median {{ fmt(fidelity.psnr_db.median) }} dB (mean {{ fmt(fidelity.psnr_db.mean) }}, range {{ fmt(fidelity.psnr_db.min) }} … {{ fmt(fidelity.psnr_db.max) }});
SSIM median {{ fmt(fidelity.ssim.median) }}; LPIPS: {% if fidelity.lpips_summary %}median {{ fmt(fidelity.lpips_summary.median) }}{% else %}{{ fidelity.lpips }}{% endif %}.</p>
<table><tr><th>dataset</th><th>frames</th><th>from</th><th>render size</th><th>PSNR median (dB)</th><th>SSIM median</th><th>brightness gap render − real (median)</th></tr>
{% for lab, d in fidelity.datasets.items() %}<tr><td>{{ lab }}</td><td class="num">{{ d.frames }}</td><td>{{ d.frames_source }}</td><td>{{ d.render_size[0] }}×{{ d.render_size[1] }}</td>
<td class="num">{{ fmt(d.psnr_db.median) }}</td><td class="num">{{ fmt(d.ssim.median) }}</td><td class="num">{{ fmt(d.brightness_gap.median) }}</td></tr>{% endfor %}</table>
<img class="plot" src="{{ img(plots.fidelity) }}" alt="fidelity distribution">
<table class="thumbs"><tr><th></th><th>real | rendered | error (|Δ|, black 0 → yellow ≥ 0.25)</th></tr>
{% for k in ["best", "median", "worst"] %}{% set e = fidelity.examples[k] %}
<tr><td><b>{{ k }}</b><br>{{ e.image }}<br>PSNR {{ fmt(e.psnr_db) }} dB<br>SSIM {{ fmt(e.ssim) }}</td><td><img src="{{ img(plots['thumb_' ~ k]) }}" alt="{{ k }} frame"></td></tr>{% endfor %}
</table>
<details><summary>per-frame values ({{ fidelity.frames | length }})</summary>
<table><tr><th>dataset</th><th>image</th><th>PSNR (dB)</th><th>SSIM</th><th>LPIPS</th><th>brightness gap</th><th>accumulation</th></tr>
{% for f in fidelity.frames %}<tr><td>{{ f.dataset }}</td><td>{{ f.image }}</td><td class="num">{{ fmt(f.psnr_db) }}</td><td class="num">{{ fmt(f.ssim) }}</td>
<td class="num">{{ fmt(f.lpips) }}</td><td class="num">{{ fmt(f.brightness_gap) }}</td><td class="num">{{ fmt(f.accumulation) }}</td></tr>{% endfor %}</table></details>
{% endif %}

<h2>Image statistics</h2>
<p class="small">All images resampled to {{ stats.size[0] }}×{{ stats.size[1] }} first. brightness = mean luma, contrast = std of luma,
colour cast = mean Lab a*, b*, sharpness = variance of the Laplacian of 255·luma, clipped = share of pixels at 0/255.</p>
<img class="plot" src="{{ img(plots.stats) }}" alt="image statistics">
<table><tr><th>dataset</th><th>kind</th><th>images</th><th>brightness</th><th>contrast</th><th>cast a*</th><th>cast b*</th><th>sharpness (median)</th><th>clipped</th></tr>
{% for lab, d in stats.datasets.items() %}<tr><td>{{ lab }}</td><td>{{ d.kind }}</td><td class="num">{{ d.images }} / {{ d.of }}</td>
<td class="num">{{ fmt(d.brightness.mean) }}</td><td class="num">{{ fmt(d.contrast.mean) }}</td><td class="num">{{ fmt(d.cast_a.mean) }}</td>
<td class="num">{{ fmt(d.cast_b.mean) }}</td><td class="num">{{ fmt(d.sharpness.median) }}</td><td class="num">{{ pct(d.clipped.mean) }}</td></tr>{% endfor %}</table>
{% if stats.real_vs_generated %}{% set c = stats.real_vs_generated %}
<p>Generated − real: brightness {{ fmt(c.brightness.gap) }}, contrast ratio {{ fmt(c.contrast_ratio) }}, sharpness ratio (medians) {{ fmt(c.sharpness_ratio) }},
colour cast gap {{ fmt(c.cast_gap_lab) }} Lab units.</p>{% else %}<p class="note">Real vs generated comparison: needs a camera and a generated dataset.</p>{% endif %}

<h2>Flags ({{ flags.count }})</h2>
<table><tr><th>dataset</th><th>kind</th><th>images</th><th>flagged images</th><th>by flag</th><th>unconfirmed, not flagged</th></tr>
{% for lab, d in flags.datasets.items() %}<tr><td>{{ lab }}</td><td>{{ d.kind }}</td><td class="num">{{ d.images }}</td>
<td class="num">{{ d.flagged_images }} ({{ pct(d.flagged_fraction) }})</td><td>{% for k, v in d.by_flag.items() %}{{ k }}: {{ v }}<br>{% else %}—{% endfor %}</td>
<td class="num">{% if d.unconfirmed_images is not none %}{{ d.unconfirmed_images }}{% else %}—{% endif %}</td></tr>{% endfor %}</table>
<p class="small">low_trust: trust &lt; {{ flag_rules.min_trust }}, likely below 20 dB. Unconfirmed: {{ flag_rules.min_trust }} ≤ trust &lt; {{ flag_rules.unconfirmed_trust }};
most such views are ≥ 20 dB but part of their surface is not confirmed by the training views (render-views --min-trust {{ flag_rules.unconfirmed_trust }} leaves them out).</p>
<p class="small">Rules: {% for k, v in flag_rules.items() %}{{ k }} = {{ v }}{% if not loop.last %}, {% endif %}{% endfor %}.</p>
{% if flags['items'] %}<table><tr><th>dataset</th><th>image</th><th>flag</th><th>reason</th></tr>
{% for f in flags['items'][:max_flags] %}<tr><td>{{ f.dataset }}</td><td>{{ f.image }}</td><td>{{ f.flag }}</td><td>{{ f.reason }}</td></tr>{% endfor %}</table>
{% if flags.count > max_flags %}<p class="note">… {{ flags.count - max_flags }} more in report.json</p>{% endif %}
{% else %}<p>No frame flagged.</p>{% endif %}

<h2>Configuration</h2>
<details><summary>all settings</summary><pre>{{ config_json }}</pre></details>
<div id="img-check" class="small"></div>
<script>
window.addEventListener("load", function () {
  var imgs = document.images, ok = 0, bad = [];
  for (var i = 0; i < imgs.length; i++) {
    if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; else bad.push(imgs[i].getAttribute("src"));
  }
  var el = document.getElementById("img-check");
  el.setAttribute("data-loaded", ok); el.setAttribute("data-broken", bad.length);
  el.textContent = "images loaded: " + ok + "/" + imgs.length + (bad.length ? " — missing: " + bad.join(", ") : "");
});
</script>
</body>
</html>
"""
