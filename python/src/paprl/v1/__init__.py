"""Generated gRPC stubs of the ``paprl.v1`` protocol (``proto/paprl/v1``): do not edit.

``python scripts/gen_protos.py`` regenerates them; a test fails when they drift from the protos.
"""
