"""Importers of recorded traffic (CommonRoad scenarios): files in, batched Scenarios out. Above ``model``."""
