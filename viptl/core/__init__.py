"""Small shared types and checks; nothing here imports the rest of viptl."""
