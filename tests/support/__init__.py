"""Test-only support: helpers the test modules import (fixtures stay in the conftest files)."""
