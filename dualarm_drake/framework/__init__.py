"""Drake framework helpers shared by every layer (imports pydrake only)."""
