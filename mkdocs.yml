site_name: jointvision
site_description: Joint angle of a tendon-driven instrument from two ArUco markers in a camera image
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Commands: commands.md
  - Files:
      - File formats: formats.md
      - CSV columns: csv.md
  - Method: method.md
  - Tendon kinematics: kinematics.md
  - Real time: realtime.md
  - Camera latency: latency.md
  - Live outputs: live.md
  - Lab and devices: lab.md
  - Batch and Dask: batch.md
  - Simulator: simulator.md
  - Benchmarks:
      - Benchmarks: benchmarks.md
      - Accuracy on real photos: real_photos.md
  - Architecture: architecture.md
  - Reference:
      - CLI: reference/cli.md
      - API:
          - Overview: api/index.md
          - Core (geometry, filters, errors, files): api/core.md
          - Camera: api/camera.md
          - Markers: api/markers.md
          - Joint: api/joint.md
          - Tendon: api/tendon.md
          - Pipeline: api/pipeline.md
          - Validation: api/validation.md

exclude_docs: |
  gen_cli.py
  make_tendon_figure.py

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_cli.py
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
