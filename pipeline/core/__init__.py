"""The bottom layer: what every other layer shares.  It imports nothing from the rest of the package.

Modules: :mod:`.errors` (the error hierarchy), :mod:`.names` (``NameIndex``),
:mod:`.vocabulary` + :mod:`.marker_expr` (marker keywords, keyword expressions),
:mod:`.matching` (the rule pairing trial markers with model markers), :mod:`.config`
(TOML run configs), :mod:`.atomic` (the one atomic-write helper, staging folders),
:mod:`.filenames` (safe, bounded, unique output names), :mod:`.reduce` (batch-independent
reductions), :mod:`.lifeline` (worker processes die with their parent), :mod:`.rotations`
(rotation maths), :mod:`.xml_lines` (line-aware XML), :mod:`.lazy` (these lazy exports).
"""

from __future__ import annotations

from .lazy import lazy_exports

__all__ = [
    "PipelineError",
    "UnreadableTrialError",
    "MarkerSetError",
    "ConfigError",
    "SessionError",
    "ModelError",
    "SolverError",
    "OutputError",
    "NameIndex",
    "Vocabulary",
    "load_vocabulary",
    "default_vocabulary",
    "match_markers",
    "MarkerMatch",
    "Config",
    "load_config",
]

_LAZY = {
    **dict.fromkeys(__all__[:8], ".errors"),
    "NameIndex": ".names",
    "Vocabulary": ".vocabulary",
    "load_vocabulary": ".vocabulary",
    "default_vocabulary": ".vocabulary",
    "match_markers": ".matching",
    "MarkerMatch": ".matching",
    "Config": ".config",
    "load_config": ".config",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
