"""The shipped CAN contract drive.dbc, installed as the package data ``hil.dbc``.

setup.py maps this folder onto ``hil.dbc``; hil/protocol/dbc.py reads it through hil/shipped.py.
"""
