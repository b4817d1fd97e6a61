"""The paper's complex grid world."""
