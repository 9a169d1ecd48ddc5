"""The eyegrasp services: `python -m services.<name>` starts one."""
