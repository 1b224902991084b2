"""The ``voxtrace`` command line, study descriptions, sweeps and reports."""
