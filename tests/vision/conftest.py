"""Keep the feature-source registry as the rest of the suite expects it.

Importing `dydex.vision` registers the `rgb` source for the whole process, and pytest imports
every test module before running any, so tests elsewhere would see it registered.
tests/envs/test_handover.py::test_feature_sources still asserts that `rgb` is unavailable without
`dydex.vision`; until the env imports the vision package itself (then `register_rgb_source()`
puts it back), the registration is undone here. The tests in this folder register what they need
with `monkeypatch`.
"""

import dydex.vision  # noqa: F401  (registers "rgb" once, at import)
from dydex.envs import features

features._FACTORIES.pop("rgb", None)
