"""The recorder: taps any Zenoh key expressions and writes them to rerun (.rrd files and/or a live viewer).

Pure modules: rr_log (numpy in, rerun calls out), blueprint (viewer layout), decimate, snapshot (renders
an .rrd to PNG). sinks owns the file/gRPC sinks and their rotation; decode turns messages into arrays;
service.py is the thin Zenoh glue.
"""
