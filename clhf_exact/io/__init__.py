"""Files: saving and loading the core objects (.npz, no pickle), PRISM/JSON export and interoperability."""
