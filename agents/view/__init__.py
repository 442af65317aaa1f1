"""The live view (`minifab view`): a web page of a running factory or a recording, served over aiohttp."""
