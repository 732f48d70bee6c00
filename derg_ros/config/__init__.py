"""Configuration files: the package's config directory and bounded YAML loading
(:mod:`~derg_ros.config.files`), vehicle files, scenario files, and where a
result came from (:mod:`~derg_ros.config.provenance`).

May import: :mod:`derg_ros.core`, :mod:`derg_ros.radio`.
"""
