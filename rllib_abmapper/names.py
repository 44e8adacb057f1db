"""The names users type: the `env:` strings of the envs and the `run:` names of the algorithms.

No imports: the algorithm packages (which name the team env as their default) and
`registration` (which registers these names with Tune) both read them from here.
"""

#: Tune registry names of the two front-ends (`config.environment("abmapper_team", ...)`).
ENV_NAMES = {"team": "abmapper_team", "per_agent": "abmapper_per_agent"}

#: Tune trainable names of the algorithms (`run: ABMapper`, `Tuner("ABMapper")`).
ALGORITHM_NAMES = ("ABMapper", "Mapper", "MapperAttention", "MapperBicNet")
