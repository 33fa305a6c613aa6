"""`probeless export-web`: a self-contained static page that shows the estimated light at work in
three.js (the page template and its script, the classic-script bundle of the vendored three.js,
the page's data and the project's own render of the same view for comparison).

- `vendor`: where set-up vendored three.js (scripts/setup.sh: npm ci into .cache/web) and
  `classic_bundle`, the ES modules turned into one classic script (pages opened from file:// may
  not load ES modules).
- `page`: `write_page(...)` writes index.html, probeless-light.js, three/three.js and reference.png.
"""
