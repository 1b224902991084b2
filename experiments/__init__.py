"""The ``voxtrace`` command line, study descriptions, the study runner and reports."""
