site_name: torchphong
site_description: Batched, differentiable, exportable Phong lighting for PyTorch
docs_dir: docs
site_dir: out/site
# Where the site and the code are published: set by whoever publishes them (make docs passes
# them on), so that the sitemap lists the pages and each page links the repository.
site_url: !ENV [TORCHPHONG_SITE_URL, null]
repo_url: !ENV [TORCHPHONG_REPO_URL, null]
strict: true
# The API reference's Griffe extension (see plugins) is not a page of the site.
exclude_docs: package_dirs.py

theme:
  name: material
  # The system fonts: a page makes no request outside the site (it may be read offline).
  font: false
  # Light or dark as the system prefers, with a toggle.
  palette:
    - media: "(prefers-color-scheme)"
      toggle:
        icon: material/brightness-auto
        name: Switch to light mode
    - media: "(prefers-color-scheme: light)"
      scheme: default
      toggle:
        icon: material/brightness-7
        name: Switch to dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      toggle:
        icon: material/brightness-4
        name: Switch to the system preference
  features:
    - navigation.sections
    - content.code.copy

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  # The example scripts shown whole on the pages, from the files themselves.
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
  - pymdownx.arithmatex:
      generic: true

plugins:
  # Words split at dots and camel case too, so that searching InputError finds tp.InputError.
  - search:
      separator: '[\s\-,:!=\[\]()"/]+|\.(?!\d)|&[lg]t;|(?!\b)(?=[A-Z][a-z])'
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # export/ is installed as torchphong.export (pyproject.toml): documented by that name.
            extensions: [docs/package_dirs.py:PackageDirs]
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
            # [`Name`][] links to the object Name means where the docstring is (its module, its imports).
            scoped_crossrefs: true

nav:
  - Getting started: index.md
  - Concepts and conventions: concepts.md
  - The lighting model: lighting.md
  - Rendering meshes: rendering.md
  - Rendering from Python: python-meshes.md
  - Gallery: gallery.md
  - Files:
      - The scene file: scene-file.md
      - The lights file and random variants: lights-file.md
      - The G-buffer file: gbuffer-file.md
  - The command line: cli.md
  - Limits: limits.md
  - The ONNX model: onnx.md
  - Relighting datasets: datasets.md
  - Inverse rendering: inverse-rendering.md
  - Training: training.md
  - Numerics and tolerances: numerics.md
  - The speed/accuracy trade: speed-accuracy.md
  - Benchmarks: benchmarks.md
  - Comparison with other renderers: comparison.md
  - API reference: api.md
  - Development: development.md
