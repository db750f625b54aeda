"""``escher view``: watch a running head live, in the Foxglove app or as PNG files.

* :mod:`.core` — pure: marks the target and the gaze on each eye's foveated view,
  keeps a rolling history of visual errors and controller dominance, and turns
  messages into plottable records. No Zenoh, no Foxglove.
* :mod:`.plots` — the history drawn with matplotlib, and PNG files written atomically.
* :mod:`.live` — the Foxglove WebSocket server (``foxglove-sdk``) and its channels.
* :mod:`.service` — the adapter: subscribes on a :class:`escher.node.Node`, feeds the
  core, publishes to the server and writes PNGs on a schedule.
* :mod:`.cli` — ``register(subparsers)`` adds the ``view`` sub-command.
"""
