"""The paper's user study (sections 5–7) run on simulated subjects: protocol, analysis, figures, report.

``tandem experiment`` wires these: :mod:`.protocol` decides who does what and drives the
sessions, :mod:`.analysis` turns the logs into the paper's tables and tests, :mod:`.figures`
draws Figs. 6–12 and :mod:`.report` writes ``report.md`` / ``summary.json``; :mod:`.sweep` runs the
study at several points of the people's and the NIP's parameters and tabulates them, and
:mod:`.cluster` runs the subjects on a Dask cluster instead of local processes.
"""
