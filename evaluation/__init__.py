"""sncm.evaluation: what ``sncm-bench`` runs — the CoRL2017 protocol on the embedded simulator, the
junction test, the scripted reference drivers, the episode runner, metrics and reports.

It drives a policy through the client (``sncm.clients``) or in process, and never imports training
or export (docs/architecture.md "Layout")."""
