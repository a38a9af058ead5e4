site_name: mkdata
site_description: UV-space makeup datasets and statistical makeup models from portrait collections
docs_dir: docs
site_dir: site
strict: true
nav:
  - Home: index.md
  - Commands: commands.md
  - Datasets and the catalog: datasets.md
  - The per-image pipeline: pipeline.md
  - Makeup extraction and removal: extraction.md
  - "Extraction: the measurements behind the defaults": extraction-record.md
  - Makeup models and reconstruction: models.md
  - Applications: applications.md
  - Evaluation and results: evaluation.md
  - Performance: performance.md
  - FLAME: flame.md
  - The UV space: uv-space.md
  - Python API: python-api.md
  - Security: security.md
  - Development: development.md
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            show_signature_annotations: true
            separate_signature: true
