"""The output layer: what a run writes and reads back.

- :mod:`.results`, :mod:`.results_writer`: DD results files and the ParaView output;
- :mod:`.plotting`: figures of data sets and responses;
- :mod:`.runfolder`: run folders, their claims and options;
- :mod:`.progress`: progress bars.

Imports :mod:`ddfenics.fem`, :mod:`ddfenics.method` and :mod:`ddfenics.data`.
"""
