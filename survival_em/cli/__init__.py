"""The ``survival-em`` command line: ``survival-em solve FILE --horizon T`` (the exact optimum of
a model in plain words, :mod:`survival_em.cli.solve`) and ``verify``, ``groundtruth``, ``sweep``
(the existing tools, given the rest of the command line). The top layer: it may import every
other layer, and nothing imports it.
"""
