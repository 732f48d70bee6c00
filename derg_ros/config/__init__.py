"""Configuration files: the package's config directory and bounded YAML loading
(:mod:`~derg_ros.config.files`), vehicle files, scenario files (their radio and wand
sections: :mod:`~derg_ros.config.radio_wand`), the command-line options that change a
scenario (:mod:`~derg_ros.config.overrides`), and where a result came from
(:mod:`~derg_ros.config.provenance`).

May import: :mod:`derg_ros.core`, :mod:`derg_ros.radio`.
"""
