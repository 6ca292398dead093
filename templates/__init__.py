"""jinja2 templates of the generated C (package data of stlgen, installed as stlgen.templates)."""
