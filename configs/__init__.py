"""The TOML configs shipped with the toolkit: ``tiny`` (CPU, tests, demo) and ``paper`` (Supp. S4).

Data only; see :func:`sketch2colab.pipelines.config.resolve_config_path`.
"""
