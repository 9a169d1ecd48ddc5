"""Generated from protos/eyegrasp/v1 by `python -m eyegrasp.codegen`. Do not edit."""
