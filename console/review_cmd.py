"""``tandem review``: a recorded session in the browser, or its 3-D scene as one HTML file."""

from __future__ import annotations

import argparse
from pathlib import Path

from tandem.common.extras import require

HELP = "review a recorded session in the browser: trajectory, assistance density, plots, metrics"
DESCRIPTION = """\
Open a session log (.mcap) in the viser console: the map, the trajectory coloured by the
assistance magnitude |HIP2|, the magnitude-weighted assistance density of the human (red) and,
with --model, of the model's replayed estimate (blue), a time slider that scrubs the chair pose,
scan, AMCL particles and camera frame (when logged), a lap selector, human vs estimated
assistance over time (paper Fig. 6), the per-lap metrics and the questionnaire.

--export-html writes the 3-D scene (map, densities, trajectory) as one self-contained HTML file;
viser's export holds the scene only, not the panels.
"""
EPILOG = """\
examples:
  tandem review runs/s03_H.mcap                          serve at http://127.0.0.1:8080
  tandem review runs/s03_H.mcap --model s03_demo.npz     add the model's estimate
  tandem review runs/s03_H.mcap --export-html s03.html   write the scene and exit
  tandem screenshot --session runs/s03_H.mcap --out s03.png
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("review", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("session", type=Path, metavar="SESSION.mcap", help="session log")
    p.add_argument("--model", type=Path, metavar="MODEL.npz", help="policy model to replay for the estimate")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    p.add_argument("--export-html", type=Path, metavar="OUT.html",
                   help="write the 3-D scene as HTML (folder created if missing)")
    p.add_argument("--no-serve", action="store_true", help="build the page (and export) but do not serve it")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    require("figures", purpose="tandem review")
    from tandem.webui.review_app import export_html, open_review, serve_forever

    app = open_review(args.session, model=args.model, host=args.host, port=args.port)
    if args.export_html is not None:
        try:
            print(f"wrote {export_html(app, args.export_html)}")
        except BaseException:
            app.server.stop()
            raise
    if args.no_serve or args.export_html is not None:
        app.server.stop()
        return 0
    print(f"review at http://{args.host}:{app.server.get_port()}  (Ctrl-C to stop)", flush=True)
    serve_forever(app)
    return 0
