"""The desktop application (SPEC §8): Qt widgets that call down into `app.engine` and `stats_library`.

No math lives here; every computation is an engine call.
"""
