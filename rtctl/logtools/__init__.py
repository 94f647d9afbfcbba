"""Offline tools on recorded logs: inspect, recover, replay to rerun, compare.

``source.load_log`` opens a controller log (``/cycle``), an emulator truth log (``/truth``)
or a session folder (``controller.mcap`` + ``truth.mcap``), tolerating files cut short by a
crash. ``report.log_report`` gives its metrics with ``rtctl sim --json``'s key names (computed
by ``rtctl.analysis.metrics``). ``plot``, ``csv_export``, ``replay`` and ``salvage`` write figures,
CSV, rerun recordings and recovered MCAPs. The commands live in ``rtctl.commands``
(``inspect_cmd``, ``log_cmd``, ``replay_cmd``, ``compare_cmd``).
"""
