from dagger_lightning.launch import main

main()
