site_name: jaxfrac
site_description: A differentiable, batched JAX simulator of fracture in disordered spring lattices
docs_dir: docs
exclude_docs: |
  _ext/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

nav:
  - Overview: index.md
  - User guide:
      - Running jaxfrac: running.md
      - Python: python.md
      - Methods, backends and precision: methods.md
      - The HDF5 file: file-format.md
      - Spring networks: network.md
      - Conventions we chose: conventions.md
  - Reproduction:
      - Reproducing the paper: experiments.md
      - The report: reproduction.md
      - Beyond the paper: beyond.md
  - Development:
      - The code: code.md
      - Tests: tests.md
      - Performance: performance.md
  - API reference:
      - Running: api/running.md
      - Methods: api/methods.md
      - The model: api/model.md
      - Results and errors: api/results.md
      - jaxfrac.io: api/io.md
      - Networks: api/network.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # griffe reads the source statically: nothing is imported, jax need not be installed
          paths: [.]
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles   # :class:`X` -> `X`
            docstring_style: google
            docstring_options:
              # the Args: blocks name no types (the signatures carry them), and one block
              # documents two keyword options together ("criterion, energy_reading")
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            members_order: source
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true

# a broken link or anchor is a warning, and `mkdocs build --strict` fails on it
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
