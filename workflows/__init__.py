"""sncm.workflows: end-to-end runs that drive every part — ``sncm demo``, ``sncm study`` and
``sncm-visualize``. Training and export are imported inside the functions that need them, so
``import sncm.workflows`` stays torch-free."""
