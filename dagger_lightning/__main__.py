from dagger_lightning.cli import main

main()
