#!/bin/bash
# The second candidate's runs (RULE2.md): run.sh with candidate 2.
exec bash "$(dirname "$0")/run.sh" 2
