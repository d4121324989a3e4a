"""Model files: reading and writing the formats users have.

``npz`` (survival-em's own ``.npz`` + JSON header, bit-for-bit round trip) and ``drn`` (Storm's
explicit format, death as an absorbing state). Depends on :mod:`survival_em.core` only.
"""
