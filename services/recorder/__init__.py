"""Recording and replay: MCAP files that Foxglove opens and escher replays bit-exact.

``mcapio`` (layout and writer), ``core`` (the recorder core), ``service`` (the bus
adapter, ``escher run recorder``), ``read`` (tolerant reading), ``play``, ``info``
(info and CSV export), ``cli`` (``escher record/play/info/export``), ``sample`` (the
committed sample's regeneration).
"""
