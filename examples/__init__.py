"""Example specifications (package data of stlgen, installed as stlgen.examples)."""
