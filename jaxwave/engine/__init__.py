"""The engine: what turns a scene into a time series of records.

A scene walks through these rooms in one direction: its particles are laid
out (``layout``), neighbour rows are built (``neighbors``), the contact law
(``contact_law``) is evaluated over the rows by the force kernel
(``forces``), groups are moved (``groups``), velocity Verlet steps
(``verlet``, with ``fire`` for minimisation), observers record
(``observers``), ``build`` composes and caches these pieces into an
engine, ``loop`` runs its chunks on the host, and ``runs`` is the API
(``run``, ``run_batch``) the rest of jaxwave calls.
"""
