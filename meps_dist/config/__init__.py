"""Configuration: the run's settings and `--set` parsing (settings.py), the hyperparameter presets
(presets.py), and the one pipeline from a user's choices to validated configs (resolve.py).

`from meps_dist.config import RunConfig` reads settings.py only; resolve.py, which builds the
algorithms' configs, is imported by name (`from meps_dist.config.resolve import resolve`). The
fields every config is built from (`doc_field`, `require`) are meps_dist/fields.py, below the
algorithms, which this package, through resolve.py, sits above.
"""

from meps_dist.config.settings import (  # noqa: F401 - the names other modules import from meps_dist.config
    ABSENT_FIELD_VALUES,
    ALIASES,
    ENV_PREFIX,
    RESUME_SETTABLE,
    RUN_SETTABLE,
    RunConfig,
    coerce,
    env_kwargs_from_json,
    env_kwargs_to_json,
    field_docs,
    field_name,
    parse_env_value,
    parse_overrides,
    saved_config,
    split_overrides,
)
