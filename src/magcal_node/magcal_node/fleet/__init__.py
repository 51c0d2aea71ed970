"""A fleet: every log of every vehicle fitted as one Dask task each, and each vehicle's history.

:mod:`.discover` finds the logs of the sources (bags, CSV files, ULog and DataFlash logs,
directories, glob patterns), names each one's vehicle and hashes its content; :mod:`.tasks`
reads and fits one log (the function ``magcal fit`` runs, handed in by the command);
:mod:`.engine` runs the tasks on a ``dask.distributed`` cluster and keeps each log's result
in the output folder as it arrives; :mod:`.history` compares each vehicle's calibrations in
time; :mod:`.table` and :mod:`.page` write the table (Parquet, CSV) and the HTML page;
:mod:`.simulate` writes a simulated fleet to test it on.

The package sits just below :mod:`magcal_node.cli` and imports the input side and the
calibration library; it never imports the command line (the fit function is a parameter).
"""
