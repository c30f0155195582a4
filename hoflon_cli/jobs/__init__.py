"""The jobs layer: one function per thing a user asks hoflon to do, between the CLI and the library.

Each job resolves its references and lineage, loads and checks its models once, runs the work
and commits its artifact (``generate``, ``train``, ``control``, ``shadow``, ``report``,
``import_data``; ``simulate`` writes no artifact). The commands in :mod:`hoflon_cli.cli` only
parse options, call one job and render its result; a notebook or a long-running service calls
the same functions. Below this layer nothing touches the store.
"""
