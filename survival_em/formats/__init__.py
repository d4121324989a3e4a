"""Model files: reading and writing the formats users have.

:func:`load` (exported as ``survival_em.load``) picks the reader by suffix or content:

* ``npz``: survival-em's own ``.npz`` + JSON header, bit-for-bit round trip (:mod:`.npz`);
* ``cassandra``: pomdp-solve's ``.POMDP`` files (:mod:`.cassandra`);
* ``prism`` / ``jani`` / ``drn``: through Storm (:mod:`.storm`, needs stormpy);

and :mod:`.drn` writes Storm's DRN (:func:`~survival_em.formats.drn.to_drn`). In memory:
:func:`~survival_em.formats.gymnasium.from_gymnasium` (toy-text ``P`` tables) and
:func:`~survival_em.formats.mdptoolbox.from_mdptoolbox` (pymdptoolbox ``(P, R)``).
Every reader raises :class:`FormatError` (a ``ModelFileError``) and records in
``model.metadata`` what it did. Depends on :mod:`survival_em.core` and, for the reward
conversion of claim C12, :mod:`survival_em.mdp.reward_mdp`.
"""

from survival_em.formats._errors import FormatError
from survival_em.formats.cassandra import read_cassandra
from survival_em.formats.gymnasium import from_gymnasium
from survival_em.formats.load import FORMATS, detect_format, load
from survival_em.formats.mdptoolbox import from_mdptoolbox
from survival_em.formats.storm import read_drn, read_jani, read_prism

__all__ = ["FormatError", "FORMATS", "detect_format", "load", "read_cassandra", "read_prism",
           "read_jani", "read_drn", "from_gymnasium", "from_mdptoolbox"]
