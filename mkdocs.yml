# The guides as a site: `mkdocs build --strict` (tests/test_docs.py builds it in the suite). Pages
# link the parts' READMEs and the results folders by relative paths outside docs/; mkdocs cannot
# serve those, so it is told not to warn on them, and tests/test_docs.py checks every such link
# resolves on disk instead.
site_name: sncm
site_description: Stochastic Navigation Command Matching -- trained, exported, served and monitored
docs_dir: docs
site_dir: runs/site
strict: true
nav:
  - Overview: index.md
  - Training and export: train-and-export.md
  - Serving and deploying: serving.md
  - Connecting a simulator: connect.md
  - The monitor for operators: monitor-runbook.md
  - Commands: commands.md
  - Architecture: architecture.md
  - Installing and testing: install-and-test.md
  - Results index: results.md
  - Reproducing a result: reproduce.md
  - What is not verified: limits.md
validation:
  links:
    not_found: info
    anchors: warn
    absolute_links: warn
    unrecognized_links: info
