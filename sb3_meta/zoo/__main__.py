from sb3_meta.zoo.launcher import main

main()
