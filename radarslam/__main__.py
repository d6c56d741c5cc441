from radarslam.cli import main

main()
