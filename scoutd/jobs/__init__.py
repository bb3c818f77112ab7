"""Every job a user can start, once, for every front end (``scoutctl``, the daemon's socket).

Owns: for each job a typed, frozen request (every option with its default, validated in one
place), its JSON form, a runner that works on a robot handle or on files and reports through
listeners, and a typed result. Must never: parse arguments, print, or import a front end
(``scoutd.cli``, ``scoutd.verbs``, ``scoutd.service``); imports point down, to
``scoutd.runtime`` and ``scoutd.learning``.
"""
