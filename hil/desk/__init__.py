"""The engineer's desk (the ``desk`` extra): offline runs on the MuJoCo plant, the campaign, the
analyses, the demo and its bench, and the plant's command line.

It may import every other part of `hil`; nothing but `hil.cli` imports it.
"""
