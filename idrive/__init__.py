"""idrive: the control daemon of an interlock-drive robot, and its tools.

``ROOT`` is the project's folder (the shipped configs and missions are under it). It lives here, with
nothing else, so that the command line can name a default file without loading the config models.
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
