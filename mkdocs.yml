# Reference documentation: `make docs` builds it offline into site/ (mkdocs build --strict).
# mkdocs + mkdocstrings-python, pinned in requirements.lock (the `docs` extra). Chosen because the
# project's documents are already Markdown (README, docs/*.md) and become pages as they are;
# griffe reads the numpydoc docstrings statically (no import of the package, so the build needs
# neither matplotlib nor numba), and --strict turns every warning
# (a broken link or cross-reference, a docstring parameter that is not in the signature) into
# an error.
site_name: dpafsa
site_description: UAV-swarm formation control (DPAF-SA), reproducible experiments, MAVLink HIL
docs_dir: docs
site_dir: site
use_directory_urls: false   # pages open from the file system (file://), no web server needed
strict: true
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/readme_sections.py
theme:
  name: readthedocs     # ships with mkdocs: no extra package, no web font
  highlightjs: false    # the theme would load highlight.js from a CDN; pages must work offline
  navigation_depth: 3
extra_css:
  - css/pygments.css   # colours of the server-side (Pygments) highlighting; no CDN
nav:
  - Home: index.md
  - Using dpafsa:
      - User guide: guide.md
      - Python API: python-api.md
      - Plug-ins: plugins.md
      - Calibration: calibrate.md
      - HIL with PX4 and ArduPilot SITL: hil.md
      - Looking at runs (MCAP, Foxglove): looking-at-runs.md
      - Learning (PettingZoo, Gymnasium): learning.md
  - Results:
      - Results and reproduction: results.md
      - Sensing, delays and consistent allocation: sensing.md
      - Safety filter: safety.md
      - Allocation at scale: scale.md
      - Performance: performance.md
  - Inside:
      - The model: MODEL.md
      - The model in the code: model-in-code.md
      - Architecture: ARCHITECTURE.md
      - API reference: reference.md
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            show_if_no_docstring: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
