"""The command-line tools (``[project.scripts]`` in ``pyproject.toml``); their logic is in :mod:`uam_baselines`."""
