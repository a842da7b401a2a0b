"""What a run leaves behind and how it is watched: the per-tick records (record.py), the run folder, the live
status line (status.py), the Rerun view (view.py, the only module that imports rerun; viewspec.py, what a
--rerun flag asks for) and the command-line flags the processes share (flags.py)."""
