"""The shipped motor/clutch configs and (in scenarios/) scenarios, installed as the package data ``hil.configs``.

setup.py maps this folder onto ``hil.configs``; hil/shipped.py reads it through importlib.resources.
"""
