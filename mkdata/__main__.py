"""python -m mkdata"""

from mkdata.cli import main

main()
